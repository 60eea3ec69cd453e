//! The live view (`vouch run --http`) in a real headless browser: Debian's Chromium driven over
//! WebDriver (chromedriver). The page loads, the track grows while the simulated flight runs, the
//! thumbnail arrives, and the page says the run ended — without a script error — once the
//! process is gone. Skipped with a message where no browser is installed (unless
//! VOUCH_REQUIRE_PEERS=1, as in CI, which installs chromium and chromium-driver).

use serde_json::{json, Value};
use std::io::{BufRead, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// One HTTP/1.1 request to 127.0.0.1:`port`: status and JSON body (read by its Content-Length:
/// chromedriver keeps connections open).
fn http(port: u16, method: &str, path: &str, body: Option<&Value>) -> Option<(u16, Value)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(60))).ok()?;
    let b = body.map(|v| v.to_string()).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{b}",
        b.len()
    )
    .ok()?;
    let mut r = std::io::BufReader::new(s);
    let mut line = String::new();
    r.read_line(&mut line).ok()?;
    let status = line.split_whitespace().nth(1)?.parse().ok()?;
    let mut len = 0usize;
    loop {
        line.clear();
        if r.read_line(&mut line).ok()? == 0 {
            return None;
        }
        let l = line.trim();
        if l.is_empty() {
            break;
        }
        if let Some((k, v)) = l.split_once(':') {
            if k.eq_ignore_ascii_case("content-length") {
                len = v.trim().parse().ok()?;
            }
        }
    }
    let mut body = vec![0u8; len];
    r.read_exact(&mut body).ok()?;
    Some((status, serde_json::from_slice(&body).unwrap_or(Value::Null)))
}

struct Driver {
    port: u16,
    session: String,
    child: Child,
}

impl Driver {
    fn start() -> Driver {
        let port = free_port();
        let child = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver");
        let t = Instant::now();
        while http(port, "GET", "/status", None).is_none_or(|(_, v)| v["value"]["ready"] != true) {
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "chromedriver did not start"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": CHROMIUM,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,900"]}}}});
        let (st, v) = http(port, "POST", "/session", Some(&caps)).expect("new session");
        assert_eq!(st, 200, "session: {v}");
        let session = v["value"]["sessionId"]
            .as_str()
            .expect("session id")
            .to_string();
        Driver {
            port,
            session,
            child,
        }
    }
    fn cmd(&self, method: &str, what: &str, body: Option<Value>) -> Value {
        let (st, v) = http(
            self.port,
            method,
            &format!("/session/{}/{what}", self.session),
            body.as_ref(),
        )
        .expect("webdriver answer");
        assert_eq!(st, 200, "{what}: {v}");
        v["value"].clone()
    }
    fn eval(&self, script: &str) -> Value {
        self.cmd(
            "POST",
            "execute/sync",
            Some(json!({"script": script, "args": []})),
        )
    }
    fn live(&self) -> Value {
        let s = self.eval("return window.vouchLive ? JSON.stringify(window.vouchLive) : null");
        s.as_str()
            .and_then(|t| serde_json::from_str(t).ok())
            .unwrap_or(Value::Null)
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = http(
            self.port,
            "DELETE",
            &format!("/session/{}", self.session),
            None,
        );
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn wait_for(what: &str, secs: u64, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(
            t.elapsed() < Duration::from_secs(secs),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[test]
fn the_live_page_shows_the_track_growing_and_survives_the_run_ending() {
    let have =
        std::path::Path::new(CHROMIUM).exists() && std::path::Path::new(CHROMEDRIVER).exists();
    if !have {
        assert!(
            std::env::var("VOUCH_REQUIRE_PEERS").as_deref() != Ok("1"),
            "chromium / chromium-driver missing (scripts/test-peers installs them)"
        );
        eprintln!("skipped: no headless browser (apt-get install chromium chromium-driver)");
        return;
    }
    let prefix = format!("vouch_live_{}_", std::process::id());
    let mut run = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "run",
            "--duration-s",
            "25",
            "--http",
            "127.0.0.1:0",
            "--ipc-prefix",
            &prefix,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("vouch run");
    let mut err = std::io::BufReader::new(run.stderr.take().expect("stderr"));
    let mut url = None;
    for _ in 0..50 {
        let mut line = String::new();
        if err.read_line(&mut line).unwrap_or(0) == 0 {
            break;
        }
        if let Some(u) = line.trim().strip_prefix("live view: ") {
            url = Some(u.to_string());
            break;
        }
    }
    let url = url.expect("vouch run printed the live view's address");
    // keep draining stderr so the run never blocks on a full pipe
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));

    let d = Driver::start();
    d.cmd("POST", "url", Some(json!({ "url": url })));
    assert_eq!(d.eval("return document.title"), "vouch — live");
    wait_for("the first poses on the page", 40, || {
        d.live()["poses"].as_u64().unwrap_or(0) >= 3
    });
    let first = d.live()["poses"].as_u64().unwrap_or(0);
    wait_for("the track to grow", 30, || {
        d.live()["poses"].as_u64().unwrap_or(0) > first + 3
    });
    wait_for("the thumbnail", 20, || d.live()["thumbLoaded"] == true);
    assert_eq!(d.live()["connected"], true);
    let ellipses = d.eval("return document.querySelectorAll('#track ellipse').length");
    assert!(
        ellipses.as_u64().unwrap_or(0) > 0,
        "2σ ellipses drawn: {ellipses}"
    );
    assert!(d.eval("return document.querySelectorAll('#track polyline').length") == 1);
    let roles = d.eval("return document.getElementById('roles').textContent");
    for r in ["camera", "bridge", "estimator"] {
        assert!(
            roles.as_str().unwrap_or("").contains(r),
            "roles table: {roles}"
        );
    }

    // the run ends: the page keeps its track and says so
    let status = run.wait().expect("vouch run ends");
    assert!(status.success(), "vouch run: {status}");
    std::thread::sleep(Duration::from_secs(3));
    let l = d.live();
    assert_eq!(l["ended"], true, "{l}");
    assert!(l["poses"].as_u64().unwrap_or(0) > first + 3, "{l}");
    assert_eq!(l["errors"], json!([]), "script errors: {l}");
    assert_eq!(
        d.eval("return document.getElementById('conn').textContent"),
        "run ended"
    );
    if let Some(png) = d.cmd("GET", "screenshot", None).as_str() {
        use base64::Engine;
        if let Ok(b) = base64::engine::general_purpose::STANDARD.decode(png) {
            let p = std::env::temp_dir().join("vouch-live-view.png");
            let _ = std::fs::write(&p, b);
            eprintln!("screenshot: {}", p.display());
        }
    }
    let _ = std::io::stderr().flush();
}
