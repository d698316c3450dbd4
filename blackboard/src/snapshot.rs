//! The daemon's snapshot of small-value entries, for the one case shared memory cannot cover: the daemon died
//! and no client held the table, so iceoryx2 removed it. Times are monotonic, so a snapshot from an earlier boot
//! (another clock) is ignored. Payload entries are not kept: their samples live in the writers' memory and a
//! restored reference to a dead writer's sample could never be read.

use std::io::{Read, Write};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use shared::value::{SmallValue, Value, ValueKind};
use shared::{EntrySlot, KeyName, Label, MAX_ENTRIES};

/// A snapshot's contents.
#[derive(Serialize)]
pub(crate) struct Saved {
    boot_id: String,
    entries: Vec<SavedEntry>,
}

/// A snapshot as read back: each entry is decoded on its own, so one damaged entry costs that entry only.
#[derive(Deserialize)]
struct Stored {
    boot_id: String,
    entries: Vec<serde_json::Value>,
}

#[derive(Serialize, Deserialize)]
struct SavedEntry {
    slot: usize,
    key: String,
    kind: u8,
    value: Vec<u8>,
    seq: u64,
    written_ns: u64,
    expires_ns: u64,
    priority: f64,
    writer_name: String,
    writer_pid: u32,
}

/// Where the snapshot lives and how it is written.
#[derive(Clone)]
pub(crate) struct Snapshot {
    path: PathBuf,
}

fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

impl Snapshot {
    pub(crate) fn new(path: PathBuf) -> Self {
        Self { path }
    }

    /// What [`Snapshot::write`] will store: the small-value entries of `slots`, copied (cheap: a few entries).
    pub(crate) fn prepare(slots: &[EntrySlot]) -> Saved {
        let entries = slots
            .iter()
            .enumerate()
            // A priority that is not a number has no JSON form (it would be written as null); no daemon stores
            // one, and should a table left by an older daemon hold one, that entry is not worth keeping.
            .filter(|(_, s)| {
                !s.key.is_empty() && !s.header.kind().is_payload() && s.header.priority.is_finite()
            })
            .map(|(slot, s)| SavedEntry {
                slot,
                key: s.key.as_str().to_owned(),
                kind: s.header.kind,
                value: s.value.as_bytes().to_vec(),
                seq: s.header.seq,
                written_ns: s.header.written_ns,
                expires_ns: s.header.expires_ns,
                priority: s.header.priority,
                writer_name: s.header.writer_name.as_str().to_owned(),
                writer_pid: s.header.writer_pid,
            })
            .collect();
        Saved {
            boot_id: boot_id(),
            entries,
        }
    }

    /// Replaces the snapshot file with `saved`, atomically (write a temporary file, then rename it). The
    /// temporary file is created exclusively, owner-only and without following links: a link planted in its
    /// place is removed (the link, never its target) and the file made anew.
    pub(crate) fn write(&self, saved: &Saved) -> std::io::Result<()> {
        let bytes = serde_json::to_vec(saved).map_err(std::io::Error::other)?;
        let tmp = self.path.with_extension("tmp");
        let mut file = match create_private(&tmp) {
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                // Left by a daemon killed while writing, or planted; unlink never follows a link.
                std::fs::remove_file(&tmp)?;
                create_private(&tmp)?
            }
            other => other?,
        };
        file.write_all(&bytes)?;
        drop(file);
        std::fs::rename(&tmp, &self.path)
    }

    /// The table as last saved in this boot; empty slots if there is none or it cannot be read (logged).
    pub(crate) fn load(&self) -> Vec<EntrySlot> {
        let mut slots = vec![EntrySlot::empty(); MAX_ENTRIES];
        let bytes = match read_private(&self.path) {
            Ok(Some(b)) => b,
            Ok(None) => return slots,
            Err(e) => {
                tracing::warn!("ignoring the snapshot {}: {e}", self.path.display());
                return slots;
            }
        };
        let saved: Stored = match serde_json::from_slice(&bytes) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("ignoring unreadable snapshot {}: {e}", self.path.display());
                return slots;
            }
        };
        if saved.boot_id != boot_id() {
            return slots;
        }
        for (n, raw) in saved.entries.into_iter().enumerate() {
            let e: SavedEntry = match serde_json::from_value(raw) {
                Ok(e) => e,
                Err(err) => {
                    tracing::warn!(
                        "ignoring entry {n} of the snapshot {}: {err}",
                        self.path.display()
                    );
                    continue;
                }
            };
            if !e.priority.is_finite() {
                tracing::warn!(
                    "ignoring entry {:?} of the snapshot {}: priority {} is not a finite number",
                    e.key,
                    self.path.display(),
                    e.priority
                );
                continue;
            }
            let kind = ValueKind::from_u8(e.kind);
            let Ok(key) = KeyName::new(&e.key) else {
                continue;
            };
            if e.slot >= MAX_ENTRIES || kind.is_payload() {
                continue;
            }
            // Re-encode through Value so a damaged file cannot plant bytes no reader can decode.
            let value = match kind {
                ValueKind::Nothing => SmallValue::empty(),
                _ => {
                    let Some(v) = decode_raw(kind, &e.value) else {
                        continue;
                    };
                    match v.encode() {
                        Ok(enc) => enc,
                        Err(_) => continue,
                    }
                }
            };
            let s = &mut slots[e.slot];
            s.key = key;
            s.value = value;
            s.header.kind = e.kind;
            s.header.seq = e.seq;
            s.header.written_ns = e.written_ns;
            s.header.expires_ns = e.expires_ns;
            s.header.priority = e.priority;
            s.header.writer_name = Label::new(&e.writer_name);
            s.header.writer_pid = e.writer_pid;
        }
        slots
    }
}

/// Creates `path` for writing: new (`O_EXCL`), 0600, and failing on a link rather than following it.
fn create_private(path: &Path) -> std::io::Result<std::fs::File> {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
}

/// The contents of `path` if it is a plain file of this user; `None` if there is none. A link, or a file of
/// another user, is an error: the snapshot decides which entries a daemon serves.
fn read_private(path: &Path) -> std::io::Result<Option<Vec<u8>>> {
    let mut file = match std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
    {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let meta = file.metadata()?;
    if !meta.is_file() || meta.uid() != shared::domain::user_id() {
        return Err(std::io::Error::other(format!(
            "not a plain file of this user (owner {})",
            meta.uid()
        )));
    }
    let mut bytes = Vec::new();
    file.read_to_end(&mut bytes)?;
    Ok(Some(bytes))
}

fn decode_raw(kind: ValueKind, bytes: &[u8]) -> Option<Value> {
    Value::decode(kind, &SmallValue::from_raw(bytes).ok()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_bad_entry_costs_that_entry_only() {
        let dir = std::env::temp_dir().join(format!("wit-snapshot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let snapshot = Snapshot::new(dir.join("table.snapshot"));
        let good = |slot: usize, key: &str, priority: serde_json::Value| {
            serde_json::json!({
                "slot": slot, "key": key, "kind": ValueKind::Int as u8,
                "value": Value::Int(7).encode().unwrap().as_bytes(),
                "seq": 1, "written_ns": 1, "expires_ns": 0, "priority": priority,
                "writer_name": "t", "writer_pid": 1,
            })
        };
        let file = serde_json::json!({
            "boot_id": boot_id(),
            "entries": [good(0, "kept", 1.0.into()), good(1, "nan", serde_json::Value::Null), "junk"],
        });
        std::fs::write(dir.join("table.snapshot"), file.to_string()).unwrap();
        let slots = snapshot.load();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(slots[0].key.as_str(), "kept");
        assert_eq!(slots[0].small_value(2), Some(Value::Int(7)));
        assert!(slots[1].key.is_empty());
    }
}
