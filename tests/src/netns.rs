//! Network namespaces joined by veth pairs, made and removed by a test
//! (needs root and iproute2). Each machine of a deployment gets its own
//! namespace and address; a link can be cut and restored.

use std::process::Command;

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
    pub hub: String,
    namespaces: Vec<String>,
    links: usize,
}

impl Lab {
    /// A hub namespace `{prefix}-hub`, with loopback up.
    pub fn new(prefix: &str) -> anyhow::Result<Self> {
        let hub = format!("{prefix}-hub");
        let mut lab = Self {
            prefix: prefix.to_owned(),
            hub: hub.clone(),
            namespaces: Vec::new(),
            links: 0,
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
        let (hub_addr, leaf_addr) = (format!("10.213.{k}.1"), format!("10.213.{k}.2"));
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
        if let Some(ns) = &leaf_ns {
            ip(&["link", "set", &leaf_if, "netns", ns])?;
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

impl Drop for Lab {
    fn drop(&mut self) {
        // Removing a namespace removes its veth ends and so their peers.
        for ns in self.namespaces.iter().rev() {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}
