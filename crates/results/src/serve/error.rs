//! What can stop `moldy serve` once its database is open (the address, the signal handler, a thread), and why a page
//! could not be answered. (A database it refuses is the store's own error, with its exit code: 2 for a file that is
//! not a moldy database.)

use std::net::SocketAddr;

use crate::figures::FigureError;
use crate::store::StoreError;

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

/// Why a page, an endpoint or a figure could not be answered: the store's or the figures' own error.
#[derive(Debug, thiserror::Error)]
pub enum PageError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Figures(#[from] FigureError),
}

impl PageError {
    /// Whether the request is at fault (an experiment or configuration that is not recorded), not the server.
    pub fn is_bad_input(&self) -> bool {
        match self {
            PageError::Store(e) => e.is_bad_input(),
            PageError::Figures(e) => e.is_bad_input(),
        }
    }
}
