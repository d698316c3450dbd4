//! The memory file: vocabulary and key–value pairs in one versioned binary file with a checksum.
//!
//! Layout (little-endian): magic `b"WITMEMv\0"`, format version (u32), dimension (u32), name count (u32), key
//! count (u64), then each name as byte length (u32) and UTF-8, then one label (u32) per key, then the keys
//! (key count × dimension f32), then the CRC-32 of everything before it (u32).
//!
//! Saving writes a temporary file in the same directory, fsyncs it, renames it over the old file and fsyncs
//! the directory, so after a crash at any moment the file is either the old or the new version, whole. A file
//! that fails any check is reported as [`StoreError::Corrupt`] and left in place; the caller decides, e.g.
//! [`MemoryStore::quarantine`] moves it aside so a fresh memory can start without destroying it.

use crate::{Associations, MemoryError};
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// First bytes of every memory file.
const MAGIC: &[u8; 8] = b"WITMEMv\0";

/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Bytes before the names: magic, version, dimension, name count, key count.
const HEADER_LEN: usize = 8 + 4 + 4 + 4 + 8;

/// Errors of the memory file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file system refused.
    #[error("memory file {path}: cannot {action}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done ("read", "write", "rename", …).
        action: &'static str,
        /// The cause.
        #[source]
        source: io::Error,
    },
    /// The file is damaged or truncated; it was left as it is.
    #[error(
        "memory file {path} is damaged ({detail}); it was not changed. Move it aside (quarantine) to start \
         with an empty memory, or restore a copy"
    )]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What check failed.
        detail: String,
    },
    /// Another process holds the file's lock: two controllers would overwrite each other's memory.
    #[error(
        "memory file {path} is in use by another controller (pid {pid}); stop that one, or give this one its \
         own file with --memory"
    )]
    InUse {
        /// The memory file.
        path: PathBuf,
        /// The holder's pid as it wrote it in the lock file (0 if unreadable).
        pid: u32,
    },
    /// The file was written by a newer or unknown format version.
    #[error("memory file {path} has format version {version}; this program reads version {FORMAT_VERSION}")]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version found.
        version: u32,
    },
    /// The file holds features of another dimension (made with another vision model).
    #[error(
        "memory file {path} holds features of dimension {found}, but the vision model gives {expected}; use \
         another memory file for this model, or quarantine this one"
    )]
    WrongDimension {
        /// The file.
        path: PathBuf,
        /// The dimension in the file.
        found: usize,
        /// The dimension asked for.
        expected: usize,
    },
}

/// One memory file on disk.
#[derive(Debug, Clone)]
pub struct MemoryStore {
    path: PathBuf,
}

impl MemoryStore {
    /// The store at `path` (nothing is read or created yet).
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The lock file beside the memory file: `<file>.lock`. The memory file itself cannot carry the lock, since
    /// each save replaces it by a rename.
    pub fn lock_path(&self) -> PathBuf {
        let mut name = self.path.file_name().unwrap_or_default().to_os_string();
        name.push(".lock");
        self.path.with_file_name(name)
    }

    /// Takes the file's lock for as long as the returned [`StoreLock`] lives (an `flock` on [`Self::lock_path`],
    /// released by the kernel however the process ends), or fails at once with [`StoreError::InUse`] naming the
    /// holder.
    pub fn lock(&self) -> Result<StoreLock, StoreError> {
        let path = self.lock_path();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).map_err(|source| self.io("create its directory", source))?;
        }
        let mut file = private_options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|source| StoreError::Io {
                path: path.clone(),
                action: "open the lock",
                source,
            })?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let pid = fs::read_to_string(&path)
                    .ok()
                    .and_then(|s| s.trim().parse().ok())
                    .unwrap_or(0);
                return Err(StoreError::InUse {
                    path: self.path.clone(),
                    pid,
                });
            }
            Err(fs::TryLockError::Error(source)) => {
                return Err(StoreError::Io {
                    path,
                    action: "lock",
                    source,
                })
            }
        }
        // The pid is for the message of whoever comes second; the lock holds without it.
        let _ = file.set_len(0);
        let _ = write!(file, "{}", std::process::id());
        let _ = file.flush();
        Ok(StoreLock { _file: file })
    }

    /// Reads the file, checking it whole; `Ok(None)` when there is no file yet. `dim` is the dimension the
    /// caller's features have; a file of another dimension is an error, not an empty memory.
    pub fn load(&self, dim: usize) -> Result<Option<Associations>, StoreError> {
        let bytes = match fs::read(&self.path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(self.io("read", source)),
        };
        decode(&bytes, dim).map(Some).map_err(|e| match e {
            Decode::Corrupt(detail) => StoreError::Corrupt {
                path: self.path.clone(),
                detail,
            },
            Decode::Version(version) => StoreError::UnsupportedVersion {
                path: self.path.clone(),
                version,
            },
            Decode::Dimension(found) => StoreError::WrongDimension {
                path: self.path.clone(),
                found,
                expected: dim,
            },
        })
    }

    /// Writes `set` atomically (temporary file, fsync, rename, fsync of the directory).
    pub fn save(&self, set: &Associations) -> Result<(), StoreError> {
        let dir = match self.path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        fs::create_dir_all(&dir).map_err(|source| self.io("create its directory", source))?;
        let mut tmp_name = self.path.file_name().unwrap_or_default().to_os_string();
        tmp_name.push(format!(".tmp-{}", std::process::id()));
        let tmp = dir.join(tmp_name);
        let written = write_file(&tmp, set);
        if let Err(source) = written {
            let _ = fs::remove_file(&tmp);
            return Err(StoreError::Io {
                path: tmp,
                action: "write",
                source,
            });
        }
        if let Err(source) = fs::rename(&tmp, &self.path) {
            let _ = fs::remove_file(&tmp);
            return Err(self.io("replace", source));
        }
        sync_dir(&dir).map_err(|source| StoreError::Io {
            path: dir,
            action: "sync the directory of",
            source,
        })
    }

    /// Moves the file aside to `<file>.corrupt-<unix seconds>` (with `-2`, `-3`, … if that exists) and returns
    /// the new path, so that a fresh memory can be started while the damaged file is kept for inspection.
    pub fn quarantine(&self) -> Result<PathBuf, StoreError> {
        let seconds = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let base = format!("{}.corrupt-{seconds}", self.path.display());
        let mut target = PathBuf::from(&base);
        let mut n = 2;
        while target.exists() {
            target = PathBuf::from(format!("{base}-{n}"));
            n += 1;
        }
        fs::rename(&self.path, &target).map_err(|source| self.io("move aside", source))?;
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            let _ = sync_dir(dir);
        }
        tracing::warn!(from = %self.path.display(), to = %target.display(), "memory file quarantined");
        Ok(target)
    }

    fn io(&self, action: &'static str, source: io::Error) -> StoreError {
        StoreError::Io {
            path: self.path.clone(),
            action,
            source,
        }
    }
}

/// The lock of a memory file, held until dropped (see [`MemoryStore::lock`]).
#[derive(Debug)]
pub struct StoreLock {
    _file: File,
}

/// Files of the memory are the owner's only: they hold what the robot was taught.
fn private_options() -> fs::OpenOptions {
    let mut o = fs::OpenOptions::new();
    o.mode(0o600);
    o
}

/// A writer that computes the CRC-32 of what passes through it.
struct Checksummed<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
}

impl<W: Write> Checksummed<W> {
    fn put(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.crc.update(bytes);
        self.inner.write_all(bytes)
    }
}

fn write_file(path: &Path, set: &Associations) -> io::Result<()> {
    // A leftover of a crashed save by a process that had our pid; created anew and exclusively, so a link
    // planted under the temporary name is never followed.
    match fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let file = private_options().write(true).create_new(true).open(path)?;
    let mut out = Checksummed {
        inner: BufWriter::with_capacity(1 << 20, file),
        crc: crc32fast::Hasher::new(),
    };
    let too_big = |what| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("too many {what} for the format"),
        )
    };
    let dim = u32::try_from(set.dim()).map_err(|_| too_big("dimensions"))?;
    let names = u32::try_from(set.vocabulary().len()).map_err(|_| too_big("names"))?;
    out.put(MAGIC)?;
    out.put(&FORMAT_VERSION.to_le_bytes())?;
    out.put(&dim.to_le_bytes())?;
    out.put(&names.to_le_bytes())?;
    out.put(&(set.len() as u64).to_le_bytes())?;
    for name in set.vocabulary() {
        out.put(&(name.len() as u32).to_le_bytes())?;
        out.put(name.as_bytes())?;
    }
    put_le(&mut out, set.labels())?;
    put_le(&mut out, set.keys())?;
    let crc = out.crc.clone().finalize();
    out.inner.write_all(&crc.to_le_bytes())?;
    let file = out.inner.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()
}

/// Writes the numbers (`u32`, `f32`: one primitive each, so its bytes reversed are its other byte order) as
/// little-endian bytes: directly from memory on little-endian machines, else in blocks.
fn put_le<W: Write, T: bytemuck::Pod>(out: &mut Checksummed<W>, values: &[T]) -> io::Result<()> {
    if cfg!(target_endian = "little") {
        return out.put(bytemuck::cast_slice(values));
    }
    for chunk in values.chunks(1 << 14) {
        let block: Vec<u8> = chunk
            .iter()
            .flat_map(|v| bytemuck::bytes_of(v).iter().rev().copied())
            .collect();
        out.put(&block)?;
    }
    Ok(())
}

fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Why bytes are not a memory file this build can use.
enum Decode {
    Corrupt(String),
    Version(u32),
    Dimension(usize),
}

/// Reads little-endian fields from a byte slice, failing instead of reading past its end.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], Decode> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(Decode::Corrupt(format!("file ends inside the {what}")));
        };
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn u32(&mut self, what: &str) -> Result<u32, Decode> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, what: &str) -> Result<u64, Decode> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
}

fn decode(bytes: &[u8], expected_dim: usize) -> Result<Associations, Decode> {
    let corrupt = |s: &str| Decode::Corrupt(s.to_string());
    if bytes.len() < HEADER_LEN + 4 {
        return Err(Decode::Corrupt(format!(
            "only {} bytes, shorter than a header",
            bytes.len()
        )));
    }
    if &bytes[..8] != MAGIC {
        return Err(corrupt("not a whatisthis memory file (wrong magic bytes)"));
    }
    let (body, crc_bytes) = bytes.split_at(bytes.len() - 4);
    let mut r = Reader { bytes: body, at: 8 };
    let version = r.u32("header")?;
    if version != FORMAT_VERSION {
        return Err(Decode::Version(version));
    }
    let dim = r.u32("header")? as usize;
    let names = r.u32("header")? as usize;
    let keys = usize::try_from(r.u64("header")?).map_err(|_| corrupt("key count too large"))?;
    // Checked before anything is allocated, so a damaged count cannot ask for terabytes.
    let minimum = keys
        .checked_mul(
            dim.checked_add(1)
                .ok_or_else(|| corrupt("dimension too large"))?,
        )
        .and_then(|n| n.checked_mul(4))
        .and_then(|n| n.checked_add(names.checked_mul(4)?))
        .and_then(|n| n.checked_add(HEADER_LEN + 4))
        .ok_or_else(|| corrupt("counts in the header are impossibly large"))?;
    if bytes.len() < minimum {
        return Err(Decode::Corrupt(format!(
            "truncated: {keys} keys of dimension {dim} need at least {minimum} bytes, the file has {}",
            bytes.len()
        )));
    }
    let stored_crc = u32::from_le_bytes([crc_bytes[0], crc_bytes[1], crc_bytes[2], crc_bytes[3]]);
    if crc32fast::hash(body) != stored_crc {
        return Err(corrupt(
            "checksum mismatch: the file is truncated or was changed",
        ));
    }
    if dim != expected_dim {
        return Err(Decode::Dimension(dim));
    }
    let mut vocabulary = Vec::with_capacity(names);
    for _ in 0..names {
        let len = r.u32("names")? as usize;
        let raw = r.take(len, "names")?;
        let name = std::str::from_utf8(raw).map_err(|_| corrupt("a name is not UTF-8"))?;
        vocabulary.push(name.to_string());
    }
    let labels: Vec<u32> = r
        .take(keys * 4, "labels")?
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let floats: Vec<f32> = r
        .take(keys * dim * 4, "keys")?
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if r.at != body.len() {
        return Err(corrupt("unexpected bytes after the keys"));
    }
    Associations::from_parts(dim, vocabulary, floats, labels)
        .map_err(|e: MemoryError| Decode::Corrupt(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn mode(p: &Path) -> u32 {
        fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn the_file_is_the_owners_and_a_planted_link_is_not_followed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.mem");
        let store = MemoryStore::new(&path);
        let victim = dir.path().join("victim");
        fs::write(&victim, b"keep").unwrap();
        let tmp = dir.path().join(format!("m.mem.tmp-{}", std::process::id()));
        std::os::unix::fs::symlink(&victim, &tmp).unwrap();
        store.save(&Associations::new(4).unwrap()).unwrap();
        assert_eq!(mode(&path), 0o600);
        assert_eq!(
            fs::read(&victim).unwrap(),
            b"keep",
            "the link's target is untouched"
        );
        assert!(store.load(4).unwrap().is_some());
    }

    #[test]
    fn a_second_lock_is_refused_naming_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let store = MemoryStore::new(dir.path().join("m.mem"));
        let held = store.lock().unwrap();
        assert_eq!(mode(&store.lock_path()), 0o600);
        let e = store.lock().unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, StoreError::InUse { pid, .. } if pid == std::process::id()),
            "{text}"
        );
        assert!(
            text.contains("is in use by another controller (pid"),
            "{text}"
        );
        drop(held);
        store.lock().unwrap();
    }
}
