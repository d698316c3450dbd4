// Drives one page of a running headless Chromium over the DevTools protocol, for tests/viewer_*.rs.
//
//   node --experimental-websocket tests/browser/cdp.mjs WS_URL PAGE_URL [WIDTH HEIGHT]
//
// WS_URL is the browser endpoint Chromium prints ("DevTools listening on ws://…"). The script opens PAGE_URL in a
// new tab, prints {"ready":true}, then answers one JSON command per stdin line with one JSON line on stdout:
//   {"cmd":"eval","expr":"…"}                        → {"ok":true,"value":…}
//   {"cmd":"wait","expr":"…","timeout_ms":5000}      → {"ok":true,"value":…} once the value is truthy, else ok:false
//   {"cmd":"screenshot","path":"/tmp/x.png"}         → {"ok":true,"bytes":N}
//   {"cmd":"quit"}                                   → closes the tab and exits
// It uses nothing but Node's own WebSocket (Node >= 20.10 with --experimental-websocket, or >= 22).

import { writeFileSync } from "node:fs";
import { createInterface } from "node:readline";

const [wsUrl, pageUrl, width = "1280", height = "900"] = process.argv.slice(2);
if (!wsUrl || !pageUrl) {
  console.error("usage: cdp.mjs WS_URL PAGE_URL [WIDTH HEIGHT]");
  process.exit(2);
}
if (typeof WebSocket === "undefined") {
  console.error("this Node.js has no WebSocket: use Node >= 20.10 with --experimental-websocket, or Node >= 22");
  process.exit(2);
}

const out = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const ws = new WebSocket(wsUrl);
let nextId = 1;
const pending = new Map();

function send(method, params = {}, sessionId) {
  const id = nextId++;
  const msg = { id, method, params };
  if (sessionId) msg.sessionId = sessionId;
  ws.send(JSON.stringify(msg));
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => {
      pending.delete(id);
      reject(new Error(method + ": no answer from Chromium in 15 s"));
    }, 15000);
    pending.set(id, { resolve, reject, timer });
  });
}

ws.addEventListener("message", (ev) => {
  const msg = JSON.parse(typeof ev.data === "string" ? ev.data : Buffer.from(ev.data).toString());
  const p = msg.id !== undefined && pending.get(msg.id);
  if (!p) return;
  pending.delete(msg.id);
  clearTimeout(p.timer);
  if (msg.error) p.reject(new Error(msg.error.message));
  else p.resolve(msg.result);
});
ws.addEventListener("close", () => {
  console.error("cdp.mjs: Chromium closed the DevTools connection");
  process.exit(3);
});
ws.addEventListener("error", () => {
  console.error("cdp.mjs: cannot reach Chromium at " + wsUrl);
  process.exit(3);
});
await new Promise((resolve) => ws.addEventListener("open", resolve, { once: true }));

const { targetId } = await send("Target.createTarget", { url: "about:blank" });
const { sessionId } = await send("Target.attachToTarget", { targetId, flatten: true });
const page = (method, params) => send(method, params, sessionId);
await page("Runtime.enable");
await page("Emulation.setDeviceMetricsOverride", {
  width: Number(width), height: Number(height), deviceScaleFactor: 1, mobile: false,
});
await page("Page.navigate", { url: pageUrl });

async function evaluate(expr) {
  const r = await page("Runtime.evaluate", { expression: expr, returnByValue: true });
  if (r.exceptionDetails) {
    throw new Error(r.exceptionDetails.exception?.description || r.exceptionDetails.text);
  }
  return r.result.value;
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function waitFor(expr, timeoutMs) {
  const end = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try {
      last = await evaluate(expr);
      if (last) return { ok: true, value: last };
    } catch (e) {
      last = String(e.message);
    }
    if (Date.now() > end) return { ok: false, value: last ?? null, error: "timed out: " + expr };
    await sleep(50);
  }
}

// The page counts as ready once its script runs.
const ready = await waitFor("document.readyState !== 'loading' && typeof render === 'function'", 15000);
if (!ready.ok) {
  out({ ready: false, error: "page did not load: " + pageUrl });
  process.exit(4);
}
out({ ready: true });

async function run(line) {
  const c = JSON.parse(line);
  switch (c.cmd) {
    case "eval":
      return { ok: true, value: (await evaluate(c.expr)) ?? null };
    case "wait":
      return await waitFor(c.expr, c.timeout_ms ?? 5000);
    case "screenshot": {
      const { data } = await page("Page.captureScreenshot", { format: "png" });
      const bytes = Buffer.from(data, "base64");
      writeFileSync(c.path, bytes);
      return { ok: true, bytes: bytes.length };
    }
    case "quit":
      await send("Target.closeTarget", { targetId }).catch(() => {});
      process.exit(0);
    default:
      return { ok: false, error: "unknown command " + c.cmd };
  }
}

const rl = createInterface({ input: process.stdin });
for await (const line of rl) {
  if (!line.trim()) continue;
  try {
    out(await run(line));
  } catch (e) {
    out({ ok: false, error: String(e.message || e) });
  }
}
process.exit(0);
