//! What can stop `moldy serve` once its database is open: the address, the signal handler, a thread. (A database it
//! refuses is the store's own error, with its exit code: 2 for a file that is not a moldy database.)

use std::net::SocketAddr;

/// Why the dashboard could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The address is taken, or not this machine's.
    #[error("listen on {addr}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Ctrl-C and SIGTERM could not be caught, so the server could not stop cleanly.
    #[error("catch Ctrl-C and SIGTERM")]
    Signals(#[source] ctrlc::Error),
    /// A worker thread could not be started.
    #[error("start a request thread")]
    Thread(#[source] std::io::Error),
}
