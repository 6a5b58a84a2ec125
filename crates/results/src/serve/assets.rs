//! The dashboard's style sheet, refresh script and icon, embedded in the binary: labs run offline, so nothing comes from a
//! CDN.

/// A file the pages link to, served from memory.
pub(super) struct Asset {
    pub name: &'static str,
    pub content_type: &'static str,
    pub body: &'static str,
}

pub(super) const ASSETS: &[Asset] = &[
    Asset {
        name: "dashboard.css",
        content_type: "text/css; charset=utf-8",
        body: include_str!("assets/dashboard.css"),
    },
    Asset {
        name: "refresh.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("assets/refresh.js"),
    },
    // Without an icon of its own, a browser asks /favicon.ico and logs the 404 as an error on every page.
    Asset { name: "favicon.svg", content_type: "image/svg+xml", body: include_str!("assets/favicon.svg") },
];

/// The asset named `name` (a name `routes` accepted).
pub(super) fn asset(name: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.name == name)
}
