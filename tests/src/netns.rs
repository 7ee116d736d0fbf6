//! Network namespaces joined by veth pairs, made and removed by a test
//! (needs root and iproute2). Each machine of a deployment gets its own
//! namespace and address; a link can be cut and restored.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crate::{Child, repo, wait_for};

/// The site's Zenoh router: `pour-router`, the workspace's own zenoh in
/// router mode, started from the shipped config files as zenohd would be.
pub fn router() -> PathBuf {
    crate::binary("pour-router")
}

/// Zenoh client flags that reach the router at `addr`.
pub fn client_of(addr: &str) -> Vec<String> {
    ["--mode", "client", "--no-multicast-scouting", "--connect"]
        .map(String::from)
        .into_iter()
        .chain([format!("tcp/{addr}:7447")])
        .collect()
}

/// Runs `ip ARGS`, failing with its stderr.
pub fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip").args(args).output()?;
    anyhow::ensure!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(())
}

/// One point-to-point link: `hub` side and `leaf` side of a /30.
#[derive(Debug, Clone)]
pub struct Link {
    pub leaf_ns: Option<String>,
    pub leaf_if: String,
    pub hub_addr: String,
    pub leaf_addr: String,
}

/// Namespaces around a hub (the site router's), removed on drop.
#[derive(Debug)]
pub struct Lab {
    prefix: String,
    /// Second octet of every address (10.{net}.{link}.1/2), distinct per lab.
    net: u8,
    pub hub: String,
    namespaces: Vec<String>,
    links: usize,
    /// Link ends in this test's own namespace, deleted explicitly on drop.
    local_ifs: Vec<String>,
}

impl Lab {
    /// A hub namespace `{prefix}-hub`, with loopback up; links get
    /// addresses in 10.{net}.0.0/16.
    pub fn new(prefix: &str, net: u8) -> anyhow::Result<Self> {
        let hub = format!("{prefix}-hub");
        let mut lab = Self {
            prefix: prefix.to_owned(),
            net,
            hub: hub.clone(),
            namespaces: Vec::new(),
            links: 0,
            local_ifs: Vec::new(),
        };
        lab.add_namespace(&hub)?;
        Ok(lab)
    }

    fn add_namespace(&mut self, ns: &str) -> anyhow::Result<()> {
        ip(&["netns", "add", ns])?;
        self.namespaces.push(ns.to_owned());
        ip(&["-n", ns, "link", "set", "lo", "up"])
    }

    /// A new namespace `{prefix}-{name}` linked to the hub; `None` links the
    /// namespace this test runs in instead (its observer).
    pub fn attach(&mut self, name: Option<&str>) -> anyhow::Result<Link> {
        let leaf_ns = match name {
            Some(n) => {
                let ns = format!("{}-{n}", self.prefix);
                self.add_namespace(&ns)?;
                Some(ns)
            }
            None => None,
        };
        self.links += 1;
        let k = self.links;
        // Interface names are at most 15 bytes.
        let (hub_if, leaf_if) = (
            format!("{}h{k}", self.prefix),
            format!("{}l{k}", self.prefix),
        );
        let net = self.net;
        let (hub_addr, leaf_addr) = (format!("10.{net}.{k}.1"), format!("10.{net}.{k}.2"));
        ip(&[
            "link", "add", &hub_if, "type", "veth", "peer", "name", &leaf_if,
        ])?;
        ip(&["link", "set", &hub_if, "netns", &self.hub])?;
        ip(&[
            "-n",
            &self.hub,
            "addr",
            "add",
            &format!("{hub_addr}/30"),
            "dev",
            &hub_if,
        ])?;
        ip(&["-n", &self.hub, "link", "set", &hub_if, "up"])?;
        let leaf = |args: &[&str]| match &leaf_ns {
            Some(ns) => ip(&[&["-n", ns][..], args].concat()),
            None => ip(args),
        };
        match &leaf_ns {
            Some(ns) => ip(&["link", "set", &leaf_if, "netns", ns])?,
            None => self.local_ifs.push(leaf_if.clone()),
        }
        leaf(&["addr", "add", &format!("{leaf_addr}/30"), "dev", &leaf_if])?;
        leaf(&["link", "set", &leaf_if, "up"])?;
        Ok(Link {
            leaf_ns,
            leaf_if,
            hub_addr,
            leaf_addr,
        })
    }

    /// Takes a link down (`up = false`) or brings it back, on the leaf side.
    pub fn set_link(&self, link: &Link, up: bool) -> anyhow::Result<()> {
        let state = if up { "up" } else { "down" };
        match &link.leaf_ns {
            Some(ns) => ip(&["-n", ns, "link", "set", &link.leaf_if, state]),
            None => ip(&["link", "set", &link.leaf_if, state]),
        }
    }
}

/// This test's Zenoh session as a client of the hub's router over `link`.
pub async fn operator_session(link: &Link) -> pour_zenoh::zenoh::Session {
    pour_zenoh::open(&pour_zenoh::ZenohArgs {
        mode: Some("client".into()),
        connect: vec![format!("tcp/{}:7447", link.hub_addr)],
        no_multicast_scouting: true,
        ..pour_zenoh::ZenohArgs::default()
    })
    .await
    .expect("the operator reaches the site router")
}

impl Lab {
    /// Starts the router with deploy/zenoh/site-router.json5 in the hub and waits
    /// until it listens, probing through `probe` (a link of this test's own
    /// namespace): clients that find no router give up.
    pub async fn start_router(&self, probe: &Link) -> Child {
        let config = repo().join("deploy/zenoh/site-router.json5");
        let config = config.to_string_lossy();
        let router = Child::spawn_program(&router(), &["-c", &config], Some(&self.hub));
        let addr: std::net::SocketAddr = format!("{}:7447", probe.hub_addr)
            .parse()
            .expect("an IPv4 address");
        wait_for(Duration::from_secs(20), || {
            std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).ok()
        })
        .await
        .expect("the router listens in the hub namespace");
        router
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        // Removing a namespace removes its veth ends and so their peers, but
        // the kernel may finish that later: this namespace's own ends go
        // now, so the next lab can take their addresses.
        for i in &self.local_ifs {
            let _ = ip(&["link", "del", i]);
        }
        for ns in self.namespaces.iter().rev() {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}
