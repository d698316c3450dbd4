//! The iceoryx2 side of a domain: its configuration and the services every process opens, defined in one place
//! so the daemon and the clients always agree on names and quality of service.

use iceoryx2::config::Config;
use iceoryx2::node::NodeCleanupFailure;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{blackboard, event, publish_subscribe, request_response};
use shared::payload::PayloadType;
use shared::protocol::{Request, Verdict};
use shared::{Domain, EntrySlot};

use crate::error::{ipc, Result};

/// Event id of an accepted write on a key's trigger service.
pub(crate) const TRIGGER_EVENT: usize = 1;

/// Most processes (nodes) of a domain that can share one service.
const MAX_NODES: usize = 128;

/// Key type of the daemon's table: the slot index.
pub(crate) type SlotIndex = u32;

/// A reader's handle on one slot of the daemon's table.
pub(crate) type SlotHandle = EntryHandle<ipc::Service, SlotIndex, EntrySlot>;

/// The request–response service between clients and the daemon.
pub(crate) type RequestService =
    request_response::PortFactory<ipc::Service, Request, (), Verdict, ()>;

/// A key's payload channel.
pub(crate) type PayloadService<P> = publish_subscribe::PortFactory<
    ipc::Service,
    [<P as PayloadType>::Elem],
    <P as PayloadType>::Header,
>;

/// iceoryx2 configuration of `domain`: its own prefix (in this user's iceoryx2 root, [`shared::domain::ipc_root`]),
/// and room for every agent of a system.
pub fn config(domain: &Domain) -> Result<Config> {
    let mut cfg = Config::default();
    cfg.global.prefix =
        FileName::new(domain.prefix().as_bytes()).map_err(ipc("set the domain prefix"))?;
    let root = format!("{}/", shared::domain::ipc_root().display());
    cfg.global
        .set_root_path(&Path::new(root.as_bytes()).map_err(ipc("set the domain root path"))?);
    let d = &mut cfg.defaults;
    d.publish_subscribe.max_nodes = MAX_NODES;
    d.publish_subscribe.max_publishers = 16;
    d.publish_subscribe.max_subscribers = 16;
    d.event.max_nodes = MAX_NODES;
    d.event.max_listeners = 96;
    d.event.max_notifiers = 96;
    d.request_response.max_nodes = MAX_NODES;
    d.request_response.max_clients = 96;
    d.request_response.max_servers = 2;
    d.blackboard.max_nodes = MAX_NODES;
    d.blackboard.max_readers = 96;
    Ok(cfg)
}

/// A node of the domain configured by `cfg`, named `name`, that ends its waits on a termination request;
/// `role` ("daemon", "client") names it in errors.
pub(crate) fn node(cfg: &Config, name: &str, role: &str) -> Result<Node<ipc::Service>> {
    let node_name = NodeName::new(name).map_err(ipc(format!("name the {role} node")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(cfg)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(ipc(format!("create the {role} node")))
}

fn name(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(ipc(format!("make a service name of {s:?}")))
}

/// Whether the daemon's table exists, asked without a node, so asking makes no file: a client waits on this
/// before it makes its node.
pub(crate) fn table_exists(cfg: &Config) -> bool {
    name("whatisthis/table")
        .ok()
        .and_then(|n| ipc::Service::does_exist(&n, cfg, MessagingPattern::Blackboard).ok())
        .unwrap_or(false)
}

/// Opens the daemon's table (clients, and a restarted daemon).
pub(crate) fn open_table(
    node: &Node<ipc::Service>,
) -> std::result::Result<blackboard::PortFactory<ipc::Service, SlotIndex>, String> {
    let n = name("whatisthis/table").map_err(|e| e.to_string())?;
    node.service_builder(&n)
        .blackboard_opener::<SlotIndex>()
        .max_readers(96)
        .max_nodes(MAX_NODES)
        .open()
        .map_err(|e| format!("{e:?}"))
}

/// Creates the daemon's table with every slot empty (daemon only).
pub(crate) fn create_table(
    node: &Node<ipc::Service>,
) -> Result<blackboard::PortFactory<ipc::Service, SlotIndex>> {
    let mut builder = node
        .service_builder(&name("whatisthis/table")?)
        .blackboard_creator::<SlotIndex>()
        .max_readers(96)
        .max_nodes(MAX_NODES);
    for i in 0..shared::MAX_ENTRIES as SlotIndex {
        builder = builder.add::<EntrySlot>(i, EntrySlot::empty());
    }
    builder.create().map_err(ipc("create the blackboard table"))
}

/// A reader of the daemon's `table` and a handle on each of its slots, in slot order. The errors say what for:
/// `reader_context` when the reader cannot be made, "`slot_verb` table slot i" when a slot cannot be opened.
pub(crate) fn slot_handles(
    table: &blackboard::PortFactory<ipc::Service, SlotIndex>,
    reader_context: &str,
    slot_verb: &str,
) -> Result<(Reader<ipc::Service, SlotIndex>, Vec<SlotHandle>)> {
    let reader = table
        .reader_builder()
        .create()
        .map_err(ipc(reader_context))?;
    let handles = (0..shared::MAX_ENTRIES)
        .map(|i| {
            reader
                .entry::<EntrySlot>(&(i as SlotIndex))
                .map_err(ipc(format!("{slot_verb} table slot {i}")))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((reader, handles))
}

/// The request–response service.
fn requests(node: &Node<ipc::Service>) -> Result<RequestService> {
    node.service_builder(&name("whatisthis/requests")?)
        .request_response::<Request, Verdict>()
        .max_active_requests_per_client(4)
        .max_response_buffer_size(4)
        .open_or_create()
        .map_err(ipc("open the request service"))
}

/// Event service clients notify to wake the daemon.
fn daemon_wake(node: &Node<ipc::Service>) -> Result<event::PortFactory<ipc::Service>> {
    event_service(node, "whatisthis/daemon")
}

/// Event service the daemon notifies, per listener, when a verdict is ready.
fn replies(node: &Node<ipc::Service>) -> Result<event::PortFactory<ipc::Service>> {
    event_service(node, "whatisthis/replies")
}

/// The services between the clients and the daemon, opened together and held as long as any port made from
/// them: the requests, the event that wakes the daemon, the event that tells a client its verdict is ready.
pub(crate) struct Exchange {
    pub(crate) requests: RequestService,
    pub(crate) wake: event::PortFactory<ipc::Service>,
    pub(crate) replies: event::PortFactory<ipc::Service>,
}

impl Exchange {
    /// Opens the three services, creating those that do not exist yet.
    pub(crate) fn open(node: &Node<ipc::Service>) -> Result<Self> {
        Ok(Self {
            requests: requests(node)?,
            wake: daemon_wake(node)?,
            replies: replies(node)?,
        })
    }
}

/// A listener of `listen_to` and a notifier of `notify`, each side's pair of event ports: the daemon listens
/// for wake-ups and notifies replies, a client the other way round. `listener` and `notifier` name them in
/// errors ("create the reply listener").
pub(crate) fn event_ports(
    listen_to: &event::PortFactory<ipc::Service>,
    listener: &str,
    notify: &event::PortFactory<ipc::Service>,
    notifier: &str,
) -> Result<(Listener<ipc::Service>, Notifier<ipc::Service>)> {
    let listening = listen_to
        .listener_builder()
        .create()
        .map_err(ipc(format!("create {listener}")))?;
    let notifying = notify
        .notifier_builder()
        .create()
        .map_err(ipc(format!("create {notifier}")))?;
    Ok((listening, notifying))
}

/// A key's trigger: notified once per accepted write.
pub(crate) fn trigger(
    node: &Node<ipc::Service>,
    key: &str,
) -> Result<event::PortFactory<ipc::Service>> {
    event_service(node, &format!("whatisthis/trigger/{key}"))
}

fn event_service(
    node: &Node<ipc::Service>,
    service: &str,
) -> Result<event::PortFactory<ipc::Service>> {
    node.service_builder(&name(service)?)
        .event()
        .open_or_create()
        .map_err(ipc(format!("open the event service {service}")))
}

/// A key's payload channel. Each reader keeps the current sample plus a few newer ones that are not yet
/// accepted, so it borrows up to 4; queues overflow safely so a slow reader never blocks a writer.
pub(crate) fn payload<P: PayloadType>(
    node: &Node<ipc::Service>,
    key: &str,
) -> Result<PayloadService<P>> {
    let service = format!("whatisthis/data/{key}");
    node.service_builder(&name(&service)?)
        .publish_subscribe::<[P::Elem]>()
        .user_header::<P::Header>()
        .max_publishers(16)
        .max_subscribers(16)
        .history_size(1)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(4)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(ipc(format!("open the payload channel {service}")))
}

/// Removes what dead processes of this domain left behind. Returns how many dead nodes were cleaned.
pub fn remove_dead_nodes(cfg: &Config) -> usize {
    let mut dead = Vec::new();
    let listed = Node::<ipc::Service>::list(cfg, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("could not list the nodes of this domain: {e:?}");
    }
    let mut cleaned = 0;
    for view in dead {
        match view.try_remove_stale_resources() {
            Ok(_) => cleaned += 1,
            // Any process of the domain may clean a dead one; another got there first.
            Err(
                NodeCleanupFailure::ResourcesAlreadyCleanedUp
                | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
            ) => {}
            Err(e) => tracing::warn!("could not remove the resources of a dead process: {e:?}"),
        }
    }
    cleaned
}

/// Removes a domain's last shared-memory file (iceoryx2's node counter, which it never deletes) and its
/// directories once no process of the domain is left, so a clean shutdown leaves nothing in `/dev/shm`.
pub(crate) struct DomainLeftovers {
    domain: Domain,
}

impl DomainLeftovers {
    pub(crate) fn new(domain: &Domain) -> Self {
        Self {
            domain: domain.clone(),
        }
    }
}

impl Drop for DomainLeftovers {
    fn drop(&mut self) {
        remove_leftovers_if_unused(&self.domain);
    }
}

/// If no node of `domain` is alive, removes what iceoryx2 leaves behind: the shared-memory files with the
/// domain's prefix. Returns whether it removed anything.
pub fn remove_leftovers_if_unused(domain: &Domain) -> bool {
    let Ok(cfg) = config(domain) else {
        return false;
    };
    remove_dead_nodes(&cfg);
    let mut alive = 0usize;
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        if !matches!(state, NodeState::Dead(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    });
    if alive > 0 {
        return false;
    }
    let mut removed = false;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for entry in dir.flatten() {
            // Exactly this domain's: `x` must not take the files of a live `x_y`.
            if domain.owns_file(&entry.file_name().to_string_lossy()) {
                removed |= std::fs::remove_file(entry.path()).is_ok();
            }
        }
    }
    // iceoryx2's folders stay: this user's other domains share them, and one may be making a node there now.
    removed |= remove_ipc_files(domain);
    removed
}

/// Removes `domain`'s files from this user's iceoryx2 directory ([`shared::domain::ipc_root`]): what its
/// processes killed with SIGKILL left there (static service files, event sockets, node records). Only for a
/// domain with no live process; other domains' files carry other prefixes and stay. Returns whether it
/// removed anything.
pub fn remove_ipc_files(domain: &Domain) -> bool {
    let root = shared::domain::ipc_root();
    let mut removed = false;
    for dir in [root.clone(), root.join("services"), root.join("nodes")] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
            if !is_dir && domain.owns_file(&entry.file_name().to_string_lossy()) {
                removed |= std::fs::remove_file(entry.path()).is_ok();
            }
        }
    }
    // A node's own folder (named by its id) holds only files with its domain's prefix.
    if let Ok(nodes) = std::fs::read_dir(root.join("nodes")) {
        for node in nodes.flatten() {
            let path = node.path();
            if !node.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let Ok(files) = std::fs::read_dir(&path) else {
                continue;
            };
            let names: Vec<String> = files
                .flatten()
                .map(|f| f.file_name().to_string_lossy().into_owned())
                .collect();
            if !names.is_empty() && names.iter().all(|n| domain.owns_file(n)) {
                removed |= std::fs::remove_dir_all(&path).is_ok();
            }
        }
    }
    removed
}
