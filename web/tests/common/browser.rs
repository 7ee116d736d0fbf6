//! Headless Chromium for the dashboard's tests: Debian's chromium and
//! chromium-driver over WebDriver (fantoccini), and what the tests read of
//! the page.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use fantoccini::{Client, ClientBuilder, Locator};
use hyper_util::client::legacy::connect::HttpConnector;

/// chromedriver, killed with the test.
pub struct Driver(pub Child);

impl Drop for Driver {
    /// Chromium too, even when a test fails before closing its session:
    /// killed alone, chromedriver would leave its browser running.
    fn drop(&mut self) {
        let tree = descendants(self.0.id());
        let _ = self.0.kill();
        let _ = self.0.wait();
        for pid in tree {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
        }
    }
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The dashboard's uPlot (npm), installed by the project's set-up.
pub fn setup_ui() {
    let setup = Command::new(repo().join("scripts/setup-ui.sh"))
        .status()
        .unwrap();
    assert!(setup.success(), "scripts/setup-ui.sh");
}

/// A WebDriver session of a headless Chromium `width` x `height`.
pub async fn chromium(width: u32, height: u32) -> (Driver, Client) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let driver = Driver(
        Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver (Debian chromium-driver, installed by scripts/setup-debian.sh)"),
    );
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "binary": "/usr/bin/chromium",
            "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--disable-background-networking", format!("--window-size={width},{height}")]
        }),
    );
    for _ in 0..50 {
        if let Ok(c) = ClientBuilder::new(HttpConnector::new())
            .capabilities(caps.clone())
            .connect(&format!("http://127.0.0.1:{port}"))
            .await
        {
            return (driver, c);
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    panic!("no WebDriver session");
}

pub async fn text_of(c: &Client, css: &str) -> String {
    match c.find(Locator::Css(css)).await {
        Ok(e) => e.text().await.unwrap_or_default(),
        Err(_) => String::new(),
    }
}

/// The text of `css` once it contains `needle` (the live UI re-renders its
/// cards, so an element found a moment ago may be gone: find it afresh).
pub async fn text_containing(c: &Client, css: &str, needle: &str) -> String {
    let mut text = String::new();
    for _ in 0..50 {
        text = text_of(c, css).await;
        if text.contains(needle) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    text
}

/// Saves a screenshot among the test's artefacts; asserts the page fits
/// the window's width.
pub async fn screenshot(c: &Client, name: &str) {
    let fits = c
        .execute(
            "return document.documentElement.scrollWidth <= window.innerWidth;",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(fits, serde_json::Value::Bool(true), "overflow in {name}");
    let shot = c.screenshot().await.unwrap();
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::write(&out, &shot).unwrap();
    assert!(shot.len() > 10_000, "a real screenshot");
    println!("screenshot: {}", out.display());
}

/// (pid, parent, CPU ticks) of every process.
fn processes() -> Vec<(u32, u32, f64)> {
    let mut stats = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(s) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // Fields after the command's closing parenthesis.
        let Some(rest) = s.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        let num = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        stats.push((pid, num(1) as u32, num(11) + num(12)));
    }
    stats
}

/// Every process descended from `root`, with its CPU ticks.
fn tree_of(root: u32) -> Vec<(u32, f64)> {
    let stats = processes();
    let mut tree = vec![(root, 0.0)];
    let mut i = 0;
    while i < tree.len() {
        let parent = tree[i].0;
        tree.extend(
            stats
                .iter()
                .filter(|(_, ppid, _)| *ppid == parent)
                .map(|(pid, _, cpu)| (*pid, *cpu)),
        );
        i += 1;
    }
    tree.remove(0);
    tree
}

fn descendants(root: u32) -> Vec<u32> {
    tree_of(root).into_iter().map(|(pid, _)| pid).collect()
}

/// CPU seconds (user + system) of every process descended from `root`.
pub fn cpu_s_of_tree(root: u32) -> f64 {
    // USER_HZ on Linux.
    tree_of(root).iter().map(|(_, cpu)| cpu).sum::<f64>() / 100.0
}
