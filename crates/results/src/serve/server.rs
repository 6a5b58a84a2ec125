//! The server: the database checked once before listening, a few threads taking requests from one listener, and
//! each request answered from a connection of its own (a reader, so it sees a writing run's last commit). Ctrl-C or
//! SIGTERM stops it between requests.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::cache::Answers;
use super::error::{PageError, ServeError};
use super::routes::{route, BadTarget, Route};
use super::{api, assets, figures, pages};
use crate::store::{Store, StoreError};

/// Requests answered at the same time: a figure takes a while to draw, and the other pages should not wait for it.
const THREADS: usize = 4;
/// How often a waiting thread looks at the stop flag.
const POLL: Duration = Duration::from_millis(200);

/// A results database the dashboard may serve: opened read-only once, so that a file that is not a moldy database
/// is refused before anything listens.
pub struct Dashboard {
    db: PathBuf,
}

/// What every request is answered from: the database's file, and the answers worked out from it so far.
pub(super) struct Shared {
    pub db: PathBuf,
    pub answers: Answers<Answer>,
}

impl Dashboard {
    /// Checks that `db` is a moldy database this build reads (the store's checks, as `moldy query` makes them).
    pub fn open(db: &Path) -> Result<Dashboard, StoreError> {
        drop(Store::open_read_only(db)?);
        Ok(Dashboard { db: db.to_path_buf() })
    }

    /// Serves the dashboard on `addr` until Ctrl-C or SIGTERM. Prints the address it listens on (the port the system
    /// chose, for port 0) before it takes the first request.
    pub fn serve(&self, addr: SocketAddr) -> Result<(), ServeError> {
        serve(&self.db, addr)
    }
}

fn serve(db: &Path, addr: SocketAddr) -> Result<(), ServeError> {
    let server = tiny_http::Server::http(addr).map_err(|source| ServeError::Bind { addr, source })?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).map_err(ServeError::Signals)?;
    // The address line says it is ready: Ctrl-C and SIGTERM already stop it cleanly.
    let bound = server.server_addr().to_ip().unwrap_or(addr);
    println!("serving {} at http://{bound}/", db.display());
    let server = Arc::new(server);
    let shared = Arc::new(Shared { db: db.to_path_buf(), answers: Answers::default() });
    let mut threads = Vec::with_capacity(THREADS);
    for n in 0..THREADS {
        let (server, stop, shared) = (Arc::clone(&server), Arc::clone(&stop), Arc::clone(&shared));
        let thread = std::thread::Builder::new()
            .name(format!("serve-{n}"))
            .spawn(move || take_requests(&server, &stop, &shared))
            .map_err(ServeError::Thread)?;
        threads.push(thread);
    }
    for thread in threads {
        let _ = thread.join();
    }
    println!("stopped");
    Ok(())
}

/// One thread's loop: answer requests until the stop flag is set.
fn take_requests(server: &tiny_http::Server, stop: &AtomicBool, shared: &Shared) {
    while !stop.load(Ordering::SeqCst) {
        // A request that cannot be read (a broken connection, bad HTTP) is tiny_http's to drop.
        if let Ok(Some(request)) = server.recv_timeout(POLL) {
            answer(request, shared);
        }
    }
}

/// An answer: its status, type and body.
#[derive(Debug, Clone)]
pub(super) struct Answer {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Vec<u8>,
}

impl Answer {
    fn ok(content_type: &'static str, body: impl Into<Vec<u8>>) -> Answer {
        Answer { status: 200, content_type, body: body.into() }
    }

    fn text(status: u16, text: impl std::fmt::Display) -> Answer {
        Answer { status, content_type: "text/plain; charset=utf-8", body: format!("{text}\n").into_bytes() }
    }
}

fn answer(request: tiny_http::Request, shared: &Shared) {
    let reply = match request.method() {
        tiny_http::Method::Get | tiny_http::Method::Head => {
            let url = request.url().to_string();
            // A bug in a page must cost that page, never the server.
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| respond(shared, &url)))
                .unwrap_or_else(|_| Answer::text(500, "the page failed to render; see the server's output"))
        }
        _ => Answer::text(405, "the dashboard only reads: GET or HEAD"),
    };
    let header = tiny_http::Header::from_bytes(&b"Content-Type"[..], reply.content_type.as_bytes());
    let mut response = tiny_http::Response::from_data(reply.body).with_status_code(reply.status);
    if let Ok(header) = header {
        response.add_header(header);
    }
    if let Ok(header) = tiny_http::Header::from_bytes(&b"Cache-Control"[..], &b"no-store"[..]) {
        response.add_header(header);
    }
    // A client that left before its answer is no concern of the server's.
    let _ = request.respond(response);
}

/// The answer to a GET of `target`.
pub(super) fn respond(shared: &Shared, target: &str) -> Answer {
    let route = match route(target) {
        Ok(route) => route,
        Err(BadTarget::NotFound(why)) => return Answer::text(404, why),
        Err(BadTarget::BadRequest(why)) => return Answer::text(400, why),
    };
    if let Route::Asset(name) = route {
        return asset(name);
    }
    // It was a moldy database at start: one that cannot be opened now (moved, replaced) is the server's trouble.
    let store = match Store::open_read_only(&shared.db) {
        Ok(store) => store,
        Err(e) => return Answer::text(503, crate::util::chain(&e)),
    };
    if let Route::Version = route {
        return api::version_json(&store).map(json).unwrap_or_else(|e| failure(&e.into()));
    }
    // Read before the data: an answer is kept under a token no newer than what it shows.
    let version = match api::version(&store) {
        Ok(version) => version,
        Err(e) => return failure(&e.into()),
    };
    let answer = shared.answers.answer(
        target,
        &version,
        || work(&store, &version, &route).unwrap_or_else(|e| failure(&e)),
        |a| a.status == 200,
    );
    Answer::clone(&answer)
}

/// What a route over the database answers, worked out now; a page carries `version`, the token its answer is kept
/// under, for its refresh script.
fn work(store: &Store, version: &str, route: &Route) -> Result<Answer, PageError> {
    match route {
        Route::Index => pages::index(store, version).map(html),
        Route::Experiment(name) => pages::experiment(store, version, name).map(html),
        Route::Figures(name) => pages::figures(store, version, name).map(html),
        Route::Figure { experiment, kind } => figure(store, experiment, *kind),
        Route::Api(query) => api::json(store, query).map(json),
        Route::Version => api::version_json(store).map(json).map_err(PageError::from),
        Route::Asset(name) => Ok(asset(name)),
    }
}

/// An embedded file; `routes` accepts only their names.
fn asset(name: &str) -> Answer {
    match assets::asset(name) {
        Some(a) => Answer::ok(a.content_type, a.body),
        None => Answer::text(404, format!("no asset `{name}`")),
    }
}

fn html(body: String) -> Answer {
    Answer::ok("text/html; charset=utf-8", body)
}

fn json(body: String) -> Answer {
    Answer::ok("application/json", body)
}

/// One figure's SVG, or 404 with what is missing.
fn figure(store: &Store, experiment: &str, kind: crate::figures::FigureKind) -> Result<Answer, PageError> {
    let drawn = figures::draw(store, experiment, &[kind])?;
    Ok(match drawn.svgs.into_iter().next() {
        Some((_, svg)) => Answer::ok("image/svg+xml", svg),
        None => {
            let why: Vec<String> = drawn.notes.iter().map(|n| n.message.clone()).collect();
            Answer::text(404, format!("figure {kind} of `{experiment}` not drawn: {}", why.join("; ")))
        }
    })
}

/// The answer to a request that failed: 404 for an experiment that is not recorded, 400 for other bad input (a
/// reference that names no configuration), 500 for the rest; the text is the error's chain.
fn failure(e: &PageError) -> Answer {
    let status = match e {
        PageError::Store(StoreError::UnknownExperiment { .. } | StoreError::NoExperiment { .. }) => 404,
        PageError::Figures(f) if f.is_bad_input() => 404,
        e if e.is_bad_input() => 400,
        _ => 500,
    };
    Answer::text(status, crate::util::chain(e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_targets_and_assets_need_no_database_and_a_lost_one_is_unavailable() {
        let missing = &Shared { db: "/nonexistent/moldy.sqlite".into(), answers: Answers::default() };
        let nope = respond(missing, "/nope");
        assert_eq!((nope.status, nope.body.as_slice()), (404, &b"no page at /nope\n"[..]));
        assert_eq!(respond(missing, "/api/iae?x=1").status, 400);
        let css = respond(missing, "/assets/dashboard.css");
        assert_eq!((css.status, css.content_type), (200, "text/css; charset=utf-8"));
        assert_eq!(css.body, include_str!("assets/dashboard.css").as_bytes());
        let lost = respond(missing, "/");
        assert_eq!(lost.status, 503);
        assert!(String::from_utf8_lossy(&lost.body).contains("/nonexistent/moldy.sqlite"));
    }
}
