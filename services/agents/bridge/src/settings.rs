//! The bridge's settings: the `[agent.settings]` table of its process set (handed over by the supervisor as JSON
//! in `WHATISTHIS_AGENT_SETTINGS`) or a TOML file of the same table (`--settings`), checked whole before anything
//! is opened.

use std::collections::HashSet;
use std::path::Path;

use serde::Deserialize;
use shared::keys;
use shared::value::ValueKind;

/// A key expression chunk a link name may not hold: Zenoh's wildcards and its reserved characters.
const ZENOH_RESERVED: &[char] = &['*', '$', '#', '?'];

/// Why the settings cannot work. The bridge then exits with `shared::exit::CONFIG_EXIT`: restarting it would
/// not help.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// Neither a file nor the supervisor's table.
    #[error(
        "no settings: run the bridge from a process set whose [[agent]] has an [agent.settings] table \
         (config/two-machines/), or pass --settings FILE"
    )]
    Missing,
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Not the table this bridge takes.
    #[error("bridge settings: {0}")]
    Parse(String),
    /// A value that cannot work.
    #[error("bridge settings: {0}")]
    Invalid(String),
}

/// One key to carry, as written: a name, or a table with options.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum KeyEntry {
    Name(String),
    Table(KeyTable),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyTable {
    key: String,
    /// Frames only: send as JPEG at this quality (1–100) instead of raw RGB.
    jpeg: Option<u8>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    host: Option<String>,
    link: Option<String>,
    #[serde(default)]
    export: Vec<KeyEntry>,
    #[serde(default)]
    import: Vec<KeyEntry>,
    #[serde(default)]
    zenoh: serde_json::Map<String, serde_json::Value>,
}

/// A key this bridge sends.
#[derive(Debug, Clone, PartialEq)]
pub struct Export {
    /// The key.
    pub key: String,
    /// JPEG quality for frames; `None`: raw.
    pub jpeg: Option<u8>,
}

/// Checked settings.
#[derive(Debug, Clone)]
pub struct Settings {
    /// This machine's name in what it sends (default: the host name).
    pub host: String,
    /// The Zenoh key prefix both ends of a link share.
    pub link: String,
    /// Keys whose local writes are sent.
    pub export: Vec<Export>,
    /// Keys whose remote writes are written here.
    pub import: Vec<String>,
    /// Zenoh's configuration as JSON (its own option names), with this bridge's defaults under it.
    pub zenoh: serde_json::Value,
}

impl Settings {
    /// The settings from `file` if given, else from the supervisor's environment variable.
    pub fn load(file: Option<&Path>) -> Result<Self, SettingsError> {
        let raw: Raw = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Read {
                    path: path.display().to_string(),
                    source,
                })?;
                toml::from_str(&text).map_err(|e| {
                    SettingsError::Parse(format!(
                        "{}: {}",
                        path.display(),
                        e.to_string().trim_end()
                    ))
                })?
            }
            None => {
                let json = std::env::var(shared::domain::AGENT_SETTINGS_ENV)
                    .ok()
                    .filter(|v| !v.is_empty())
                    .ok_or(SettingsError::Missing)?;
                serde_json::from_str(&json).map_err(|e| SettingsError::Parse(e.to_string()))?
            }
        };
        Self::check(raw)
    }

    /// Parses the TOML text of a settings table.
    #[cfg(test)]
    pub fn from_toml(text: &str) -> Result<Self, SettingsError> {
        let raw: Raw = toml::from_str(text)
            .map_err(|e| SettingsError::Parse(e.to_string().trim_end().to_owned()))?;
        Self::check(raw)
    }

    fn check(raw: Raw) -> Result<Self, SettingsError> {
        let invalid = SettingsError::Invalid;
        let host = match raw.host {
            Some(h) => h,
            None => host_name(),
        };
        if host.is_empty() || host.contains(char::is_control) {
            return Err(invalid(format!("host {host:?} is not a name")));
        }
        let link = raw.link.unwrap_or_else(|| "whatisthis".to_owned());
        if link.is_empty()
            || link.starts_with('/')
            || link.ends_with('/')
            || link.contains("//")
            || link.contains(ZENOH_RESERVED)
        {
            return Err(invalid(format!(
                "link {link:?} is not a Zenoh key prefix (non-empty, no leading, trailing or double '/', none of \
                 * $ # ?)"
            )));
        }
        let mut export = Vec::new();
        for e in raw.export {
            let (key, jpeg) = match e {
                KeyEntry::Name(key) => (key, None),
                KeyEntry::Table(t) => (t.key, t.jpeg),
            };
            let kind = declared(&key, "export")?;
            if let Some(q) = jpeg {
                if kind != ValueKind::Frame {
                    return Err(invalid(format!(
                        "export {key:?}: jpeg applies to frames; {key} holds {}",
                        kind.name()
                    )));
                }
                if !(1..=100).contains(&q) {
                    return Err(invalid(format!(
                        "export {key:?}: jpeg quality {q} is not 1 to 100"
                    )));
                }
            }
            export.push(Export { key, jpeg });
        }
        let mut import = Vec::new();
        for e in raw.import {
            let key = match e {
                KeyEntry::Name(key) => key,
                KeyEntry::Table(KeyTable { key, jpeg: None }) => key,
                KeyEntry::Table(KeyTable { key, .. }) => {
                    return Err(invalid(format!(
                        "import {key:?}: jpeg is the sender's choice (an export option)"
                    )))
                }
            };
            declared(&key, "import")?;
            import.push(key);
        }
        for (list, keys) in [
            (
                "export",
                export.iter().map(|e| e.key.as_str()).collect::<Vec<_>>(),
            ),
            ("import", import.iter().map(String::as_str).collect()),
        ] {
            let mut seen = HashSet::new();
            if let Some(dup) = keys.iter().find(|k| !seen.insert(**k)) {
                return Err(invalid(format!("{list} names {dup:?} twice")));
            }
        }
        if export.is_empty() && import.is_empty() {
            return Err(invalid(
                "nothing to carry: name keys under export and/or import".into(),
            ));
        }
        let zenoh = zenoh_json(raw.zenoh);
        // Zenoh checks its own options; a mistake there is a settings mistake too.
        zenoh_config(&zenoh)?;
        Ok(Self {
            host,
            link,
            export,
            import,
            zenoh,
        })
    }

    /// The Zenoh key expression a key travels on.
    pub fn key_expr(&self, key: &str) -> String {
        format!("{}/{key}", self.link)
    }
}

/// The declared kind of a key this bridge carries: the bridge carries only keys both domains declare, so what
/// arrives can be checked against the declaration.
fn declared(key: &str, list: &str) -> Result<ValueKind, SettingsError> {
    shared::KeyName::new(key).map_err(|e| SettingsError::Invalid(format!("{list}: {e}")))?;
    keys::spec(key).map(|s| s.kind).ok_or_else(|| {
        let known: Vec<&str> = keys::SYSTEM_KEYS.iter().map(|k| k.name).collect();
        SettingsError::Invalid(format!(
            "{list} {key:?}: not a key this domain declares ({})",
            known.join(", ")
        ))
    })
}

/// The user's Zenoh options over this bridge's defaults: multicast scouting off, so a bridge links only to the
/// endpoints it is given (two robots in one network would otherwise find each other's links by name); no listening
/// unless asked (a Zenoh peer otherwise listens on every interface, a door a connecting bridge does not need); a lost
/// peer tried again every quarter second at first and at least every second (Zenoh's own 1 s doubling to 4 s
/// would leave a robot blind for seconds after a link comes back).
fn zenoh_json(user: serde_json::Map<String, serde_json::Value>) -> serde_json::Value {
    let mut config = serde_json::json!({
        "scouting": { "multicast": { "enabled": false } },
        "listen": { "endpoints": [] },
        "connect": { "retry": { "period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2 } },
    });
    merge(&mut config, serde_json::Value::Object(user));
    config
}

/// `over`'s values replace `base`'s, table by table.
fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// Zenoh's configuration from its JSON.
pub fn zenoh_config(json: &serde_json::Value) -> Result<zenoh::Config, SettingsError> {
    zenoh::Config::from_json5(&json.to_string())
        .map_err(|e| SettingsError::Invalid(format!("zenoh: {e}")))
}

/// This machine's host name, or "localhost" when it has none.
fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is writable for its length; gethostname writes at most that and NUL-terminates when
    // the name fits.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(0);
    match std::str::from_utf8(&buf[..end]) {
        Ok(name) if rc == 0 && !name.is_empty() => name.to_owned(),
        _ => "localhost".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_two_way_link_reads_with_zenoh_options_over_the_defaults() {
        let s = Settings::from_toml(
            "host = 'a'\nlink = 'lab/robot1'\nexport = [{ key = 'camera', jpeg = 80 }, 'name']\n\
             import = ['features']\n[zenoh]\nmode = 'peer'\nlisten.endpoints = ['tcp/127.0.0.1:0']\n",
        )
        .expect("good settings");
        assert_eq!(s.host, "a");
        assert_eq!(
            s.export,
            [
                Export {
                    key: "camera".into(),
                    jpeg: Some(80)
                },
                Export {
                    key: "name".into(),
                    jpeg: None
                }
            ]
        );
        assert_eq!(s.import, ["features"]);
        assert_eq!(s.key_expr("audio/candidate"), "lab/robot1/audio/candidate");
        assert_eq!(s.zenoh["scouting"]["multicast"]["enabled"], false);
        assert_eq!(s.zenoh["mode"], "peer");
        let on =
            Settings::from_toml("import = ['name']\n[zenoh]\nscouting.multicast.enabled = true\n")
                .expect("good settings");
        assert_eq!(on.zenoh["scouting"]["multicast"]["enabled"], true);
        assert!(!on.host.is_empty());
    }

    #[test]
    fn settings_that_cannot_work_are_refused_with_the_reason() {
        for (text, says) in [
            ("import = ['objects']", "not a key this domain declares"),
            (
                "export = [{ key = 'name', jpeg = 80 }]",
                "jpeg applies to frames",
            ),
            ("export = [{ key = 'camera', jpeg = 0 }]", "not 1 to 100"),
            (
                "import = [{ key = 'camera', jpeg = 50 }]",
                "sender's choice",
            ),
            ("import = ['name', 'name']", "twice"),
            ("link = 'a/*'\nimport = ['name']", "not a Zenoh key prefix"),
            ("", "nothing to carry"),
            ("import = ['name']\nexprot = []", "unknown field"),
            ("import = ['name']\n[zenoh]\nmode = 'sideways'", "zenoh"),
        ] {
            let e = Settings::from_toml(text).expect_err(text).to_string();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }
}
