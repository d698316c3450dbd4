//! Isolation domains. Every process of one run shares a domain; two runs (or two tests) in different domains
//! never see each other's shared memory. A domain maps to an iceoryx2 file prefix and root directory.

use std::fmt;
use std::path::PathBuf;

/// Environment variable naming the domain when `--domain` is not given.
pub const DOMAIN_ENV: &str = "WHATISTHIS_DOMAIN";
/// Environment variable that hands an agent its `[agent.settings]` table of the process set, as JSON (the
/// supervisor expands `${VAR}` in its strings first). An agent with structured settings, the bridge, reads them
/// from here when it is not given a settings file.
pub const AGENT_SETTINGS_ENV: &str = "WHATISTHIS_AGENT_SETTINGS";

/// The domain used when neither `--domain` nor `WHATISTHIS_DOMAIN` is set.
pub const DEFAULT_DOMAIN: &str = "default";

/// Longest domain name. iceoryx2 names its event sockets `<ipc_root>/<prefix><listener id>.event`, the id up to
/// about 32 digits, and a Unix socket's path holds at most 107 bytes; with the name once in the prefix (and not
/// in the directory) 24 characters fit for user ids of up to 7 digits.
pub const MAX_DOMAIN_LEN: usize = 24;

/// Last character of a domain's file prefix: one that domain names cannot hold.
pub const PREFIX_END: char = '.';

/// A validated domain name.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Domain(String);

/// Why a domain name was refused.
#[derive(Debug, thiserror::Error)]
pub enum DomainError {
    /// Empty, too long, or with characters other than ASCII letters, digits, `-` and `_`.
    #[error(
        "invalid domain name {0:?}: use 1 to {MAX_DOMAIN_LEN} ASCII letters, digits, '-' or '_'"
    )]
    Invalid(String),
}

impl Domain {
    /// Checks `name` and makes a domain of it.
    pub fn new(name: &str) -> Result<Self, DomainError> {
        let ok = !name.is_empty()
            && name.len() <= MAX_DOMAIN_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if ok {
            Ok(Self(name.to_owned()))
        } else {
            Err(DomainError::Invalid(name.to_owned()))
        }
    }

    /// The domain a binary runs in: the `--domain` argument if given, else `WHATISTHIS_DOMAIN`, else the default.
    pub fn resolve(cli: Option<&str>) -> Result<Self, DomainError> {
        match cli {
            Some(name) => Self::new(name),
            None => match std::env::var(DOMAIN_ENV) {
                Ok(name) if !name.is_empty() => Self::new(&name),
                _ => Self::new(DEFAULT_DOMAIN),
            },
        }
    }

    /// The domain's name.
    pub fn name(&self) -> &str {
        &self.0
    }

    /// File-name prefix of every iceoryx2 resource of this domain (shared memory in `/dev/shm` included):
    /// `wit_<uid>_<name>.`.
    ///
    /// The user id keeps two users' domains of one name apart in `/dev/shm`, which all users share. The prefix
    /// ends in [`PREFIX_END`], which no domain name holds, so one domain's prefix is never the start of
    /// another's (`x` and `x_y`): a file starts with it exactly when it is this domain's.
    pub fn prefix(&self) -> String {
        format!("wit_{}_{}{PREFIX_END}", user_id(), self.0)
    }

    /// Whether the file `name` (in `/dev/shm` or [`ipc_root`]) is one of this domain's iceoryx2 files.
    pub fn owns_file(&self, name: &str) -> bool {
        name.starts_with(&self.prefix())
    }

    /// The domain's own directory, `/tmp/whatisthis-<uid>/<name>/`: the daemon's snapshot, the supervisor's
    /// files. Owner-only, like [`user_root`] above it.
    pub fn root(&self) -> PathBuf {
        user_root().join(&self.0)
    }
}

/// This process's effective user id: whose files it makes and may trust.
pub fn user_id() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The directory of every file of this user's domains, `/tmp/whatisthis-<uid>`, created owner-only (0700).
///
/// Not `$XDG_RUNTIME_DIR`: every process of a domain must find the same directory, and a process started by a
/// service manager or over ssh may not have that variable when its peers do.
pub fn user_root() -> PathBuf {
    PathBuf::from(format!("/tmp/whatisthis-{}", user_id()))
}

/// iceoryx2's root directory (its node and service files, its event sockets), shared by this user's domains:
/// their files carry each domain's [`Domain::prefix`], so they never meet. Kept apart from the domains' own
/// directories, and short: event sockets live here, and a Unix socket's path is limited to 107 bytes. A domain
/// name cannot start with `.`, so no domain directory is this one.
pub fn ipc_root() -> PathBuf {
    user_root().join(".ipc")
}

/// The domain whose iceoryx2 file `name` is (the reverse of [`Domain::prefix`]), if it is one of this user's.
pub fn domain_of_file(name: &str) -> Option<Domain> {
    let rest = name.strip_prefix(&format!("wit_{}_", user_id()))?;
    let (domain, _) = rest.split_once(PREFIX_END)?;
    Domain::new(domain).ok()
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_plain_names_and_refuses_others() {
        assert!(Domain::new("test-fig3_42").is_ok());
        for bad in ["", "a b", "a/b", "é", &"x".repeat(MAX_DOMAIN_LEN + 1)] {
            assert!(Domain::new(bad).is_err(), "{bad:?} should be refused");
        }
    }

    #[test]
    fn prefix_and_root_carry_the_name() {
        let d = Domain::new("t1").unwrap();
        assert_eq!(d.prefix(), format!("wit_{}_t1.", user_id()));
        assert!(d.root().ends_with("t1"));
        assert!(d.root().starts_with(user_root()));
        assert!(ipc_root().starts_with(user_root()));
    }

    #[test]
    fn a_domain_never_owns_the_files_of_a_domain_its_name_starts() {
        let x = Domain::new("x").unwrap();
        let x_y = Domain::new("x_y").unwrap();
        let file_of = |d: &Domain| format!("{}0354a209_1581.data", d.prefix());
        assert!(x.owns_file(&file_of(&x)));
        assert!(!x.owns_file(&file_of(&x_y)));
        assert!(!x_y.owns_file(&file_of(&x)));
        assert_eq!(domain_of_file(&file_of(&x_y)), Some(x_y));
        assert_eq!(domain_of_file("iox2_abc.data"), None);
        assert_eq!(
            domain_of_file("wit_4000000000_x.a.data"),
            None,
            "another user's"
        );
    }
}
