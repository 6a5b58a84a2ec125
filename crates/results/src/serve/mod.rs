//! `moldy serve`: a read-only web dashboard over the results database, for watching a run and browsing its
//! results. The pages are drawn on the server from the tables `moldy query` prints (whole without JavaScript), the
//! JSON endpoints are `moldy query … --format json` byte for byte, figures are `moldy figures`' SVGs, and a small
//! embedded script reloads a page when the database changes. Nothing is ever written to the results directory.
//!
//! `routes` decodes a request target, `api` answers the JSON endpoints, `pages` the HTML, `figures` draws the SVGs,
//! `assets` holds the embedded CSS, script and icon, `cache` keeps answers while the data stays as it was,
//! `parallel` works out the parts of one answer side by side, and `server` listens and hands each request its own
//! connection.

mod api;
mod assets;
mod cache;
mod error;
mod figures;
mod pages;
mod parallel;
mod routes;
mod server;

pub use error::{PageError, ServeError};
pub use server::Dashboard;
