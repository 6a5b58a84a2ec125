//! Headless Chromium, driven over WebDriver (W3C, as ChromeDriver speaks it): Debian's `chromium` and
//! `chromium-driver`, ChromeDriver on a port of its own choosing, one session in a fresh profile, pages loaded and
//! scripts run in them, the browser's console read, and screenshots saved as PNG files.

use std::io::BufRead;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use base64::Engine as _;

use super::{send, Killed};

/// One entry of the browser's console (or of its own log: a failed request, an uncaught exception).
#[derive(Debug, Clone)]
pub struct ConsoleEntry {
    pub level: String,
    pub source: String,
    pub message: String,
}

impl ConsoleEntry {
    /// An error: a `console.error`, an uncaught exception, a request that failed.
    pub fn is_error(&self) -> bool {
        self.level == "SEVERE"
    }
}

/// A headless Chromium session; closed, and ChromeDriver stopped, when dropped.
pub struct Browser {
    _driver: Killed,
    driver: SocketAddr,
    session: String,
    _profile: tempfile::TempDir,
}

/// The first program named `name` on `PATH`.
fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join(name)).find(|p| p.is_file())
}

impl Browser {
    /// Starts ChromeDriver and a headless Chromium session, or says why there is none here.
    pub fn start() -> Result<Browser, String> {
        let chromium = on_path("chromium").ok_or("no `chromium` on PATH (install Debian's chromium)")?;
        let chromedriver =
            on_path("chromedriver").ok_or("no `chromedriver` on PATH (install Debian's chromium-driver)")?;
        let mut child = Command::new(&chromedriver)
            .arg("--port=0")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("{} does not start: {e}", chromedriver.display()))?;
        let stdout = std::io::BufReader::new(child.stdout.take().expect("piped"));
        let driver = Killed(child);
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in stdout.lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut port = None;
        for _ in 0..20 {
            let line = rx.recv_timeout(Duration::from_secs(30)).map_err(|_| "ChromeDriver printed no port")?;
            if let Some(p) = line.split("started successfully on port ").nth(1) {
                port = p.trim_end_matches('.').trim().parse::<u16>().ok();
                break;
            }
        }
        let port = port.ok_or("ChromeDriver printed no port")?;
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let profile = tempfile::tempdir().map_err(|e| format!("no profile directory: {e}"))?;
        // Headless as root needs no sandbox; the rest keeps Chromium off the network this machine does not have.
        let args = [
            "--headless=new".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--window-size=1280,1000".into(),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        let capabilities = serde_json::json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": chromium, "args": args},
            "goog:loggingPrefs": {"browser": "ALL"},
        }}});
        let answer = send(addr, "POST", "/session", Some(&capabilities.to_string()));
        let value = serde_json::from_str::<serde_json::Value>(&answer.body).map_err(|e| format!("{e}"))?;
        let session = value["value"]["sessionId"]
            .as_str()
            .ok_or_else(|| format!("Chromium did not start: {}", answer.body))?
            .to_string();
        Ok(Browser { _driver: driver, driver: addr, session, _profile: profile })
    }

    /// A WebDriver command of this session: its `value`, or a panic with the driver's error.
    fn command(&self, method: &str, path: &str, body: Option<serde_json::Value>) -> serde_json::Value {
        let target = format!("/session/{}{path}", self.session);
        let answer = send(self.driver, method, &target, body.map(|b| b.to_string()).as_deref());
        let value: serde_json::Value = serde_json::from_str(&answer.body)
            .unwrap_or_else(|e| panic!("{method} {path}: not JSON ({e}): {}", answer.body));
        assert_eq!(answer.status, 200, "{method} {path}: {value}");
        value["value"].clone()
    }

    /// Loads `url` and waits for its load event.
    pub fn goto(&self, url: &str) {
        self.command("POST", "/url", Some(serde_json::json!({ "url": url })));
    }

    /// Runs `script` (a function body) in the page and returns what it returns.
    pub fn eval(&self, script: &str) -> serde_json::Value {
        self.command("POST", "/execute/sync", Some(serde_json::json!({ "script": script, "args": [] })))
    }

    /// The console entries since the last call (ChromeDriver hands each out once).
    pub fn console(&self) -> Vec<ConsoleEntry> {
        let entries = self.command("POST", "/se/log", Some(serde_json::json!({ "type": "browser" })));
        entries
            .as_array()
            .expect("a list of log entries")
            .iter()
            .map(|e| ConsoleEntry {
                level: e["level"].as_str().unwrap_or_default().to_string(),
                source: e["source"].as_str().unwrap_or_default().to_string(),
                message: e["message"].as_str().unwrap_or_default().to_string(),
            })
            .collect()
    }

    /// Saves the whole page as a PNG file at `path` (the window grown to the page's height, up to 6000 pixels) and
    /// returns its bytes.
    pub fn screenshot(&self, path: &Path) -> Vec<u8> {
        // Back to a small window first: a page shorter than the window measures the window's height.
        self.command("POST", "/window/rect", Some(serde_json::json!({ "width": 1280, "height": 600 })));
        let height = self.eval("return document.documentElement.scrollHeight;").as_f64().unwrap_or(1000.0);
        let rect = serde_json::json!({ "width": 1280, "height": height.clamp(600.0, 6000.0) as u32 + 120 });
        self.command("POST", "/window/rect", Some(rect));
        let text = self.command("GET", "/screenshot", None);
        let png = base64::engine::general_purpose::STANDARD
            .decode(text.as_str().expect("a base64 screenshot"))
            .expect("the screenshot is base64");
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "the screenshot is not a PNG");
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(path, &png).unwrap();
        png
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // Closes Chromium; ChromeDriver is killed after it. A failure here must not hide the test's own.
        let (driver, target) = (self.driver, format!("/session/{}", self.session));
        let _ = std::panic::catch_unwind(move || send(driver, "DELETE", &target, None));
    }
}
