//! The monitor's web dashboard in a real browser: Debian's chromium,
//! headless, driven through WebDriver (chromedriver). While a simulated
//! crane runs in real time through the site's router, the page's counter
//! of received points grows, its fleet table lists the crane, and a
//! screenshot shows the twist trace drawn.
//!
//! Needs `chromium` and `chromium-driver` (./test.sh installs them): plain
//! `cargo test` lists it as ignored; run without them it fails saying so.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use std::time::{Duration, Instant};

use base64::Engine;
use lab::distributed::Children;
use rtg_tests::site::TestSite;
use serde_json::{json, Value};

fn demo() -> &'static str {
    env!("CARGO_BIN_EXE_rtg-testbed")
}

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// A chromedriver process and one headless chromium session on it:
/// the few WebDriver commands (W3C) the test needs.
struct Browser {
    driver: Child,
    base: String,
    session: String,
}

impl Browser {
    fn start() -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        rtg_tests::external::program("chromium", "chromium");
        let driver = Command::new(rtg_tests::external::program(
            "chromedriver",
            "chromium-driver",
        ))
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver starts");
        let base = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        while ureq::get(&format!("{base}/status")).call().is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not answer");
            std::thread::sleep(Duration::from_millis(50));
        }
        let created: Value = ureq::post(&format!("{base}/session"))
            .send_json(json!({
                "capabilities": { "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": {
                        "binary": "/usr/bin/chromium",
                        // A container runs as root without a user namespace
                        // for chromium's sandbox, and a small /dev/shm.
                        "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                                 "--disable-dev-shm-usage", "--window-size=1200,1000"]
                    }
                }}
            }))
            .expect("a headless chromium session")
            .into_json()
            .unwrap();
        let session = created["value"]["sessionId"]
            .as_str()
            .expect("a session id")
            .to_owned();
        Browser {
            driver,
            base,
            session,
        }
    }

    fn command(&self, path: &str, body: Value) -> Value {
        let url = format!("{}/session/{}/{path}", self.base, self.session);
        let reply: Value = ureq::post(&url)
            .send_json(body)
            .unwrap_or_else(|e| panic!("WebDriver {path}: {e}"))
            .into_json()
            .unwrap();
        reply["value"].clone()
    }

    fn go(&self, url: &str) {
        self.command("url", json!({ "url": url }));
    }

    fn script(&self, script: &str) -> Value {
        self.command("execute/sync", json!({ "script": script, "args": [] }))
    }

    fn screenshot(&self) -> Vec<u8> {
        let url = format!("{}/session/{}/screenshot", self.base, self.session);
        let reply: Value = ureq::get(&url).call().unwrap().into_json().unwrap();
        base64::engine::general_purpose::STANDARD
            .decode(reply["value"].as_str().unwrap())
            .unwrap()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = ureq::delete(&format!("{}/session/{}", self.base, self.session)).call();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

fn points_on_page(browser: &Browser) -> u64 {
    let text = browser.script("return document.getElementById('points-received').textContent;");
    text.as_str().unwrap().parse().unwrap()
}

#[test]
#[ignore = "needs chromium and chromium-driver (Debian): ./test.sh sets them up"]
fn the_dashboard_charts_a_running_crane_in_a_real_browser() {
    let site = TestSite::new("dashboard").unwrap();
    let mut children = Children::default();
    site.start_router(&mut children, Path::new(demo())).unwrap();
    let (_, url) = site
        .start_dashboard(&mut children, Path::new(demo()), &["--crane", "61"])
        .unwrap();

    // The page is open before the crane exists: it must pick it up.
    let browser = Browser::start();
    browser.go(&url);
    assert_eq!(points_on_page(&browser), 0);
    let title = browser.script("return document.title;");
    assert_eq!(title, "RTG anti-twist: fleet");

    let (plant, controller) = site
        .start_realtime_crane(
            &mut children,
            Path::new(demo()),
            61,
            &root().join("scenarios/ci-short.toml"),
        )
        .unwrap();

    let deadline = Instant::now() + Duration::from_secs(30);
    while points_on_page(&browser) == 0 {
        assert!(Instant::now() < deadline, "no point reached the page");
        std::thread::sleep(Duration::from_millis(50));
    }
    let first = points_on_page(&browser);
    std::thread::sleep(Duration::from_secs(1));
    let second = points_on_page(&browser);
    // 100 samples and up to 100 commands a second; the page gets them in
    // ticks of 100 ms, so at least half a second's worth must show.
    assert!(
        second >= first + 50,
        "the counter grew from {first} to {second} in 1 s"
    );
    let row = browser.script(
        "const r = document.querySelector('#fleet tbody tr'); return r ? r.dataset.crane : null;",
    );
    assert_eq!(row, "61", "the fleet table lists the crane");
    let title = browser.script("return document.getElementById('crane-title').textContent;");
    assert_eq!(title, "crane 61");
    let png = browser.screenshot();
    let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    std::fs::write(&shot, &png).unwrap();
    eprintln!("screenshot: {}", shot.display());

    // The twist trace is drawn in #1f5fbf: the screenshot has a line of it.
    let image = image::load_from_memory(&png).unwrap().to_rgb8();
    assert!(image.width() >= 900, "{}x{}", image.width(), image.height());
    let trace = image
        .pixels()
        .filter(|p| {
            let [r, g, b] = p.0;
            r.abs_diff(0x1f) < 40 && g.abs_diff(0x5f) < 40 && b.abs_diff(0xbf) < 40
        })
        .count();
    assert!(trace > 200, "{trace} pixels of the twist trace in {shot:?}");

    children
        .wait_output(plant, Duration::from_secs(60))
        .unwrap();
    children
        .wait_output(controller, Duration::from_secs(30))
        .unwrap();
    // The API agrees with the page: the crane, and nothing crossed into it.
    let fleet: Value = ureq::get(&format!("{url}api/fleet"))
        .call()
        .unwrap()
        .into_json()
        .unwrap();
    assert_eq!(fleet[0]["crane"], 61, "{fleet}");
    assert!(fleet[0]["messages"].as_u64().unwrap() >= 600, "{fleet}");
    assert_eq!(fleet.as_array().unwrap().len(), 1);
    // DNS rebinding: the same loopback address reached under another name
    // (its Host header) is refused.
    let forged = ureq::get(&format!("{url}api/fleet"))
        .set("Host", "rebound.attacker.example")
        .call();
    assert!(
        matches!(forged, Err(ureq::Error::Status(403, _))),
        "a forged Host was answered: {forged:?}"
    );
}

/// Beyond loopback the dashboard refuses to start without logins, and with
/// them answers only a request that carries one (HTTP basic
/// authentication); before, it served the whole site to anyone who
/// reached the port.
#[test]
fn beyond_loopback_the_dashboard_serves_only_behind_a_login() {
    let site = TestSite::new("dashboard-login").unwrap();
    let mut children = Children::default();
    site.start_router(&mut children, Path::new(demo())).unwrap();
    let web = |extra: &[&str]| {
        let mut command = Command::new(demo());
        command
            .args(["monitor", "web", "--bind", "0.0.0.0:0"])
            .args(extra)
            .arg("--zenoh-config")
            .arg(site.client("monitor"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        command
    };
    let refused = web(&[]).output().unwrap();
    assert!(!refused.status.success());
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(said.contains("--login-file"), "{said}");

    let logins = site.site.dir.join("dashboard-logins");
    {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&logins)
            .unwrap();
        writeln!(f, "ops:correct-horse").unwrap();
    }
    let child = web(&["--login-file", logins.to_str().unwrap()])
        .spawn()
        .unwrap();
    let index = children.push("dashboard", child);
    let url = children
        .wait_for_stderr_line(index, "dashboard at ", Duration::from_secs(20))
        .unwrap();
    let url = url.replace("0.0.0.0", "127.0.0.1");
    let basic = |login: &str| {
        format!(
            "Basic {}",
            base64::engine::general_purpose::STANDARD.encode(login)
        )
    };
    let anonymous = ureq::get(&format!("{url}api/fleet")).call();
    assert!(
        matches!(anonymous, Err(ureq::Error::Status(401, _))),
        "{anonymous:?}"
    );
    let wrong = ureq::get(&format!("{url}api/fleet"))
        .set("Authorization", &basic("ops:battery-staple"))
        .call();
    assert!(
        matches!(wrong, Err(ureq::Error::Status(401, _))),
        "{wrong:?}"
    );
    let fleet = ureq::get(&format!("{url}api/fleet"))
        .set("Authorization", &basic("ops:correct-horse"))
        .call()
        .expect("the right login is answered");
    assert_eq!(fleet.status(), 200);
}
