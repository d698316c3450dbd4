//! The real processes of one benchmark case, started as children in an iceoryx2 domain of their own: the release
//! binaries built first, each child's log in a file, and, when the case is dropped, every child stopped before the
//! domain's files are removed, so a case leaves nothing in `/dev/shm`.

use std::path::Path;

use harness::{Children, TestDomain};

/// Builds `bins` in release mode, as the benchmarks measure them, and checks that they are where the children
/// are started from: beside this runner, which `scripts/bench` runs from the release build.
pub fn build_release(bins: &[&str]) -> anyhow::Result<()> {
    let root = crate::repo::root()?;
    let mut args = Vec::new();
    for b in bins {
        args.extend(["--bin", *b]);
    }
    crate::repo::build_release(&root, &args)?;
    crate::repo::need_binaries(&harness::bin_dir(), bins)
}

/// The children of one case and their domain.
pub struct System {
    /// Declared first, so dropped (stopped) first.
    pub procs: Children,
    domain: TestDomain,
}

impl System {
    /// A fresh domain named after `tag`, no children yet; their logs go to `logs/<name>.log`.
    pub fn new(tag: &str, logs: &Path) -> anyhow::Result<Self> {
        Ok(Self {
            procs: Children::new(logs)?,
            domain: TestDomain::new(tag),
        })
    }

    /// Starts the release binary `bin args…` in this domain as `name`, logging at `info` (the readiness lines the
    /// benchmarks wait for); returns its index in [`System::procs`].
    pub fn start(&mut self, name: &str, bin: &str, args: &[&str]) -> anyhow::Result<usize> {
        start_in(&mut self.procs, self.domain.name(), name, bin, args)
    }

    /// [`System::start`] into another set of children, for a child that is stopped before the rest (it is
    /// stopped when `set` is dropped).
    pub fn start_in(
        &self,
        set: &mut Children,
        name: &str,
        bin: &str,
        args: &[&str],
    ) -> anyhow::Result<usize> {
        start_in(set, self.domain.name(), name, bin, args)
    }
}

fn start_in(
    set: &mut Children,
    domain: &str,
    name: &str,
    bin: &str,
    args: &[&str],
) -> anyhow::Result<usize> {
    let args: Vec<String> = args.iter().map(|a| (*a).to_owned()).collect();
    let env = [("WHATISTHIS_DOMAIN", domain), ("RUST_LOG", "info")];
    let program = harness::bin_dir().join(bin);
    Ok(set.spawn_with_env(name, "agent", &program, &args, &env)?)
}

/// The next line child `child` of `procs` prints on stdout, waiting until `deadline` (`None` when it passes); the
/// other children's lines meanwhile are not wanted and dropped.
pub fn line_of(
    procs: &Children,
    child: usize,
    deadline: std::time::Instant,
) -> anyhow::Result<Option<String>> {
    while let Some(line) = procs.next_line(deadline)? {
        if line.child == child {
            return Ok(Some(line.text));
        }
    }
    Ok(None)
}
