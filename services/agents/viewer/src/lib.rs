//! The viewer agent's logic: what a person sees of the robot, as one local web page — the live camera picture
//! with the name the robot last said drawn over it (gone when the entry expires, as in the paper), the robot's
//! face drawn from the `face` entry, the last exchange (`dialogue`) and a live table of every blackboard entry.
//!
//! The blackboard is read in one thread (a [`blackboard::Space`] is not `Send`): [`board_loop::ViewerAgent`] turns
//! entries into a [`state::PageState`] and the newest frame into a JPEG, and hands both as plain data to the
//! [`hub::Hub`]. The HTTP side ([`http`]) serves the page and pushes the hub's updates to browsers with
//! server-sent events and an MJPEG stream.
//!
//! This crate must never write to the blackboard, never wait on the camera (it reads the newest frame only when
//! a browser wants one, so it cannot slow the camera or perception), and never listen on a non-loopback
//! address unless asked to with `--allow-remote`.

pub mod board_loop;
pub mod encode;
pub mod http;
pub mod hub;
pub mod state;

/// The exit code of a viewer that cannot run as configured (its port taken, an address refused).
pub use shared::exit::CONFIG_EXIT;

/// Why the viewer cannot start or serve.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// The port is taken by another program.
    #[error(
        "cannot listen on {addr}: the address is already in use (another viewer?) — stop that program or \
         choose another port with --port"
    )]
    PortInUse {
        /// The address asked for.
        addr: std::net::SocketAddr,
    },
    /// A non-loopback address without `--allow-remote`.
    #[error(
        "refusing to listen on {addr}: it is not a loopback address, so other machines could watch the \
         camera — use --bind 127.0.0.1, or add --allow-remote if that is really wanted"
    )]
    RemoteRefused {
        /// The address asked for.
        addr: std::net::IpAddr,
    },
    /// Any other failure to listen.
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        /// The address asked for.
        addr: std::net::SocketAddr,
        /// What the system said.
        source: std::io::Error,
    },
}

impl ViewerError {
    /// Whether the error lies in what was asked for (the address), so that starting again cannot help.
    pub fn is_configuration(&self) -> bool {
        match self {
            ViewerError::PortInUse { .. } | ViewerError::RemoteRefused { .. } => true,
            ViewerError::Listen { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::AddrNotAvailable | std::io::ErrorKind::PermissionDenied
            ),
        }
    }
}
