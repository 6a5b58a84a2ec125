//! What can stop `moldy serve` before or while it serves. A database it refuses keeps the store's own error (and its
//! exit code, 2 for a file that is not a moldy database) as its source.

use std::net::SocketAddr;

/// Why the dashboard could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The results database is missing, is not a moldy database, or cannot be read.
    #[error("serve the results database")]
    Database(#[source] crate::Error),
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
