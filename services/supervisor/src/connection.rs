//! Which processes have a live blackboard connection — the supervisor's and the chaos test's meaning of an
//! agent being "back". A process is connected when it is registered, with a live iceoryx2 node, at all three
//! services every `Space` and the daemon open: the table, the request service and the reply event. A client
//! opens the reply event last, and the daemon the table last, so being at all three means `Space::open` (or
//! `Daemon::start`) has finished. Checking this only reads iceoryx2's service records: it creates no node.

use std::collections::{HashMap, HashSet};

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use shared::Domain;

/// The services a connected process is registered at.
pub const CONNECTION_SERVICES: [&str; 3] = [
    "whatisthis/table",
    "whatisthis/requests",
    "whatisthis/replies",
];

/// Pids of the processes of `domain` that have a live blackboard connection (empty when there is no daemon
/// yet or the domain cannot be read).
pub fn connected_pids(domain: &Domain) -> HashSet<u32> {
    let Ok(cfg) = blackboard::ipc::config(domain) else {
        return HashSet::new();
    };
    let mut per_service: HashMap<&'static str, HashSet<u32>> = HashMap::new();
    let listed = ipc::Service::list(&cfg, |details| {
        let name = details.static_details.name().as_str();
        if let Some(&wanted) = CONNECTION_SERVICES.iter().find(|s| **s == name) {
            let pids = per_service.entry(wanted).or_default();
            if let Some(dynamic) = &details.dynamic_details {
                for node in &dynamic.nodes {
                    if let NodeState::Alive(view) = node {
                        if let Some(d) = view.details() {
                            pids.insert(d.process_id().value() as u32);
                        }
                    }
                }
            }
        }
        CallbackProgression::Continue
    });
    if listed.is_err() {
        return HashSet::new();
    }
    let mut sets = CONNECTION_SERVICES
        .iter()
        .map(|s| per_service.remove(s).unwrap_or_default());
    let first = sets.next().unwrap_or_default();
    sets.fold(first, |acc, s| acc.intersection(&s).copied().collect())
}

/// Whether the process `pid` has a live blackboard connection in `domain`.
pub fn is_connected(domain: &Domain, pid: u32) -> bool {
    connected_pids(domain).contains(&pid)
}

/// Files of `domain` in `/dev/shm` (exactly its own: never those of a domain whose name starts with its name).
pub fn shm_files(domain: &Domain) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| domain.owns_file(n))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Removes what dead processes of `domain` left behind, and the domain's last files once no process of it is
/// alive. Returns the files still in `/dev/shm` afterwards.
pub fn clean_domain(domain: &Domain) -> Vec<String> {
    match blackboard::ipc::config(domain) {
        Ok(cfg) => {
            let n = blackboard::ipc::remove_dead_nodes(&cfg);
            if n > 0 {
                tracing::info!("removed the resources of {n} dead process(es)");
            }
        }
        Err(e) => tracing::warn!("cannot read domain {domain}: {e}"),
    }
    blackboard::ipc::remove_leftovers_if_unused(domain);
    shm_files(domain)
}
