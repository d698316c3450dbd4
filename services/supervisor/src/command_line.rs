//! Command lines of agents: splitting a `swap --with 'SPEC'` string into words, expanding `${VAR}` and `~`,
//! and finding the binary. No shell is ever involved: an agent's command line is exactly the words given.

use std::fmt;
use std::path::{Path, PathBuf};

/// What is wrong with a command line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecError {
    /// Nothing to run.
    #[error("the command line is empty")]
    Empty,
    /// A quote was opened and never closed.
    #[error("unbalanced {0} quote in {1:?}")]
    Unbalanced(char, String),
    /// `${VAR}` names a variable that is not set.
    #[error("${{{0}}} in {1:?} is not set (set it, or write ${{{0}:-default}})")]
    Unset(String, String),
    /// `${` without its `}`.
    #[error("unclosed ${{ in {0:?}")]
    Unclosed(String),
}

/// An agent's command: the binary (a name looked up in the binary folders and `PATH`, or a path) and its
/// arguments, already expanded.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CommandSpec {
    /// Binary name or path.
    pub program: String,
    /// Arguments.
    pub args: Vec<String>,
}

impl CommandSpec {
    /// From a binary and arguments as a config file gives them; expands each.
    pub fn from_parts(program: &str, args: &[String]) -> Result<Self, SpecError> {
        let program = expand(program)?;
        if program.is_empty() {
            return Err(SpecError::Empty);
        }
        let args = args.iter().map(|a| expand(a)).collect::<Result<_, _>>()?;
        Ok(Self { program, args })
    }

    /// From one string such as `camera --source synthetic --fps 60` (single and double quotes group words,
    /// a backslash escapes the next character).
    pub fn parse(line: &str) -> Result<Self, SpecError> {
        let words = split_words(line)?;
        let (first, rest) = words.split_first().ok_or(SpecError::Empty)?;
        Self::from_parts(first, rest)
    }

    /// Finds the binary: a path containing `/` is taken as it is, a relative one against `workdir` (the
    /// agents' folder, when the process set names one); a bare name is looked up in `dirs`, then in `PATH`.
    pub fn resolve(&self, dirs: &[PathBuf], workdir: Option<&Path>) -> Result<PathBuf, String> {
        resolve_binary(&self.program, dirs, workdir)
    }
}

impl fmt::Display for CommandSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&quote(&self.program))?;
        for a in &self.args {
            write!(f, " {}", quote(a))?;
        }
        Ok(())
    }
}

fn quote(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:=,@%+".contains(c));
    if plain {
        word.to_owned()
    } else {
        format!("'{}'", word.replace('\'', r"'\''"))
    }
}

/// Expands file patterns in arguments when the agent starts (the files may appear after `up`): an argument
/// whose last path component holds `*` becomes the sorted, comma-separated list of matching files, keeping a
/// `scheme:` prefix — `wav:/s/audio/*.wav` → `wav:/s/audio/a.wav,/s/audio/b.wav`. No match is an error.
pub fn expand_patterns(args: &[String]) -> Result<Vec<String>, String> {
    args.iter().map(|a| expand_pattern(a)).collect()
}

fn expand_pattern(arg: &str) -> Result<String, String> {
    let Some(slash) = arg.rfind('/') else {
        return Ok(arg.to_owned());
    };
    let (head, pattern) = (&arg[..slash], &arg[slash + 1..]);
    if !pattern.contains('*') {
        return Ok(arg.to_owned());
    }
    let (scheme, dir) = match head.find(':') {
        Some(i) if !head[..i].contains('/') => (&head[..=i], &head[i + 1..]),
        _ => ("", head),
    };
    let dir = if dir.is_empty() { "/" } else { dir };
    let mut found: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| format!("{arg}: cannot read {dir}: {e}"))?
        .flatten()
        .filter_map(|e| e.file_name().to_str().map(str::to_owned))
        .filter(|n| wildcard(pattern, n))
        .map(|n| format!("{}/{n}", dir.trim_end_matches('/')))
        .collect();
    if found.is_empty() {
        return Err(format!("{arg}: no file in {dir} matches {pattern}"));
    }
    found.sort();
    Ok(format!("{scheme}{}", found.join(",")))
}

/// `*` matches any run of characters; everything else matches itself.
fn wildcard(pattern: &str, name: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == name,
        Some((first, rest)) => {
            let Some(mut tail) = name.strip_prefix(first) else {
                return false;
            };
            let parts: Vec<&str> = rest.split('*').collect();
            let (last, middle) = parts.split_last().unwrap_or((&"", &[]));
            for m in middle {
                match tail.find(m) {
                    Some(i) => tail = &tail[i + m.len()..],
                    None => return false,
                }
            }
            tail.len() >= last.len() && tail.ends_with(last)
        }
    }
}

/// The last component of a binary path (`target/release/camera` → `camera`).
pub fn file_name(program: &str) -> &str {
    program.rsplit('/').next().unwrap_or(program)
}

/// Splits a command line into words like a shell would, without expanding anything.
pub fn split_words(line: &str) -> Result<Vec<String>, SpecError> {
    let mut words = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        match c {
            '\'' | '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some(q) if q == c => break,
                        Some('\\') if c == '"' => match chars.next() {
                            Some(n) => cur.push(n),
                            None => return Err(SpecError::Unbalanced(c, line.to_owned())),
                        },
                        Some(x) => cur.push(x),
                        None => return Err(SpecError::Unbalanced(c, line.to_owned())),
                    }
                }
            }
            '\\' => {
                in_word = true;
                if let Some(n) = chars.next() {
                    cur.push(n);
                }
            }
            c if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            c => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        words.push(cur);
    }
    Ok(words)
}

/// Expands a leading `~` (or `~/`), and `${VAR}` / `${VAR:-default}` anywhere. `WHATISTHIS_CACHE` falls back to
/// the project's cache directory when unset, as every binary does, and `WHATISTHIS_DOMAIN_DIR` is the domain's
/// own owner-only directory (`/tmp/whatisthis-<uid>/<domain>`, [`shared::Domain::root`]).
pub fn expand(word: &str) -> Result<String, SpecError> {
    let mut out = String::new();
    let rest = if word == "~" || word.starts_with("~/") {
        out.push_str(&home());
        &word[1..]
    } else {
        word
    };
    let mut s = rest;
    while let Some(i) = s.find("${") {
        out.push_str(&s[..i]);
        let after = &s[i + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| SpecError::Unclosed(word.to_owned()))?;
        let inner = &after[..end];
        let (name, default) = match inner.split_once(":-") {
            Some((n, d)) => (n, Some(d)),
            None => (inner, None),
        };
        match (lookup(name), default) {
            (Some(v), _) => out.push_str(&v),
            (None, Some(d)) => out.push_str(d),
            (None, None) => return Err(SpecError::Unset(name.to_owned(), word.to_owned())),
        }
        s = &after[end + 1..];
    }
    out.push_str(s);
    Ok(out)
}

/// The variable a process set uses for its domain's directory (e.g. a replay's own memory file).
pub const DOMAIN_DIR_VAR: &str = "WHATISTHIS_DOMAIN_DIR";

fn lookup(name: &str) -> Option<String> {
    match std::env::var(name) {
        Ok(v) if !v.is_empty() => Some(v),
        _ if name == shared::paths::CACHE_ENV => {
            Some(shared::paths::cache_dir().display().to_string())
        }
        _ if name == DOMAIN_DIR_VAR => shared::Domain::resolve(None)
            .ok()
            .map(|d| d.root().display().to_string()),
        _ => None,
    }
}

fn home() -> String {
    std::env::var("HOME").unwrap_or_else(|_| "/".into())
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    p.metadata()
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// Finds `program` (see [`CommandSpec::resolve`]); the error says where it looked and how to build it.
pub fn resolve_binary(
    program: &str,
    dirs: &[PathBuf],
    workdir: Option<&Path>,
) -> Result<PathBuf, String> {
    if program.contains('/') {
        let p = match workdir {
            Some(w) => w.join(program),
            None => PathBuf::from(program),
        };
        return if is_executable(&p) {
            Ok(p)
        } else if p.exists() {
            Err(format!("{program} is not an executable file"))
        } else {
            Err(format!("binary {program} does not exist"))
        };
    }
    let path_dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect())
        .unwrap_or_default();
    for d in dirs.iter().chain(path_dirs.iter()) {
        let p = d.join(program);
        if is_executable(&p) {
            return Ok(p);
        }
    }
    let searched: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    Err(format!(
        "binary {program:?} not found in {} or PATH (build it: `cargo build --release --bin {program}`, or give \
         its path)",
        if searched.is_empty() {
            "the binary folders".to_owned()
        } else {
            searched.join(", ")
        }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_like_a_shell() {
        assert_eq!(
            split_words(r#"camera --source 'folder:/a b' --key "x\"y" z\ w"#).unwrap(),
            ["camera", "--source", "folder:/a b", "--key", "x\"y", "z w"]
        );
        assert_eq!(split_words("  ").unwrap(), Vec::<String>::new());
        assert!(split_words("a 'b").is_err());
        assert_eq!(CommandSpec::parse(" ").unwrap_err(), SpecError::Empty);
    }

    #[test]
    fn expands_variables_and_home() {
        std::env::set_var("WIT_SPEC_TEST", "v");
        assert_eq!(expand("a${WIT_SPEC_TEST}b").unwrap(), "avb");
        assert_eq!(expand("${WIT_SPEC_UNSET_X:-d}").unwrap(), "d");
        assert!(matches!(
            expand("${WIT_SPEC_UNSET_X}"),
            Err(SpecError::Unset(..))
        ));
        assert!(matches!(expand("${oops"), Err(SpecError::Unclosed(_))));
        assert!(expand("~/x").unwrap().ends_with("/x"));
        assert!(!expand("~/x").unwrap().starts_with('~'));
        assert!(!expand("${WHATISTHIS_CACHE}/scenario")
            .unwrap()
            .starts_with('$'));
    }

    #[test]
    fn display_quotes_what_needs_it() {
        let c = CommandSpec::parse("camera --source 'folder:/a b'").unwrap();
        assert_eq!(c.to_string(), "camera --source 'folder:/a b'");
        assert_eq!(CommandSpec::parse(&c.to_string()).unwrap(), c);
    }

    #[test]
    fn patterns_become_file_lists() {
        assert!(wildcard("*.wav", "a.wav"));
        assert!(wildcard("q*_*.wav", "q1_cup.wav"));
        assert!(!wildcard("*.wav", "a.wav.txt"));
        assert!(!wildcard("a*a", "a"));
        let dir = std::env::temp_dir().join(format!("sup-glob-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["b.wav", "a.wav", "c.txt"] {
            std::fs::write(dir.join(f), b"").unwrap();
        }
        let d = dir.display();
        assert_eq!(
            expand_pattern(&format!("wav:{d}/*.wav")).unwrap(),
            format!("wav:{d}/a.wav,{d}/b.wav")
        );
        assert!(expand_pattern(&format!("wav:{d}/*.flac"))
            .unwrap_err()
            .contains("no file"));
        assert_eq!(expand_pattern("--fps").unwrap(), "--fps");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_missing_binary_says_where_it_looked() {
        let e =
            resolve_binary("no-such-agent-bin", &[PathBuf::from("/nowhere")], None).unwrap_err();
        assert!(e.contains("/nowhere") && e.contains("cargo build"), "{e}");
        assert!(resolve_binary("/no/such/file", &[], None).is_err());
        assert!(resolve_binary("sh", &[], None).is_ok());
        // A relative path is the agents' folder's.
        let sh = resolve_binary("bin/sh", &[], Some(Path::new("/"))).unwrap();
        assert_eq!(sh, Path::new("/bin/sh"));
        assert!(resolve_binary("./no-such-file", &[], Some(Path::new("/"))).is_err());
    }
}
