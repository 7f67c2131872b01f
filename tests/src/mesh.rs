//! A terminal's network made by a test: a network namespace per crane's PC
//! and one for the site, each crane joined to the site by a veth pair of
//! its own, and one more pair from the test's own namespace to the site,
//! where the test's sessions stand as remote consoles. The site's router
//! answers on [`SITE_ADDRESS`] (on the site's loopback, reached over each
//! pair); nothing is forwarded between the pairs, so a crane reaches the
//! site router and nothing else. Needs root and iproute2's `ip`; removed
//! when dropped.

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context};
use lab::distributed::Children;
use protocol::CraneId;

/// The site router's address, on the site namespace's loopback.
pub const SITE_ADDRESS: &str = "10.77.0.1";

/// The namespaces and links of one test.
pub struct Mesh {
    tag: String,
    cranes: Vec<CraneId>,
    namespaces: Vec<String>,
}

/// Runs `ip ARGS`, failing with what it said.
fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .context("running ip (iproute2): ./test.sh installs it")?;
    if !out.status.success() {
        bail!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

impl Mesh {
    /// The site's namespace and one per crane, named after `tag` and this
    /// process (interface names must fit 15 bytes: keep `tag` short).
    pub fn new(tag: &str, cranes: &[CraneId]) -> anyhow::Result<Mesh> {
        let tag = format!("{tag}{}", std::process::id() % 100_000);
        let mut mesh = Mesh {
            tag,
            cranes: cranes.to_vec(),
            namespaces: Vec::new(),
        };
        mesh.add_namespace(&mesh.site_ns())?;
        let site = mesh.site_ns();
        ip(&[
            "-n",
            &site,
            "addr",
            "add",
            &format!("{SITE_ADDRESS}/32"),
            "dev",
            "lo",
        ])?;
        for (i, crane) in cranes.iter().enumerate() {
            let ns = mesh.crane_ns(*crane);
            mesh.add_namespace(&ns)?;
            let (site_end, crane_end) = mesh.link_names(i + 1);
            let subnet = format!("10.77.{}", i + 1);
            mesh.pair(
                (&site_end, &site, &format!("{subnet}.1/24")),
                (&crane_end, &ns, &format!("{subnet}.2/24")),
            )?;
            ip(&[
                "-n",
                &ns,
                "route",
                "add",
                &format!("{SITE_ADDRESS}/32"),
                "via",
                &format!("{subnet}.1"),
            ])?;
        }
        // The test's own namespace: a remote console's way to the site.
        let (site_end, own_end) = mesh.link_names(250);
        ip(&[
            "link", "add", &own_end, "type", "veth", "peer", "name", &site_end,
        ])?;
        ip(&["link", "set", &site_end, "netns", &site])?;
        ip(&["addr", "add", "10.77.250.2/24", "dev", &own_end])?;
        ip(&["link", "set", &own_end, "up"])?;
        ip(&[
            "-n",
            &site,
            "addr",
            "add",
            "10.77.250.1/24",
            "dev",
            &site_end,
        ])?;
        ip(&["-n", &site, "link", "set", &site_end, "up"])?;
        ip(&[
            "route",
            "add",
            &format!("{SITE_ADDRESS}/32"),
            "via",
            "10.77.250.1",
        ])?;
        Ok(mesh)
    }

    fn add_namespace(&mut self, ns: &str) -> anyhow::Result<()> {
        ip(&["netns", "add", ns])?;
        self.namespaces.push(ns.to_owned());
        ip(&["-n", ns, "link", "set", "lo", "up"])
    }

    /// A veth pair, each end in its namespace with its address, up.
    fn pair(&self, a: (&str, &str, &str), b: (&str, &str, &str)) -> anyhow::Result<()> {
        ip(&["link", "add", a.0, "type", "veth", "peer", "name", b.0])?;
        for (name, ns, address) in [a, b] {
            ip(&["link", "set", name, "netns", ns])?;
            ip(&["-n", ns, "addr", "add", address, "dev", name])?;
            ip(&["-n", ns, "link", "set", name, "up"])?;
        }
        Ok(())
    }

    /// The site end's and the other end's interface names of link `i`.
    fn link_names(&self, i: usize) -> (String, String) {
        (format!("{}s{i}", self.tag), format!("{}c{i}", self.tag))
    }

    /// The site's namespace.
    pub fn site_ns(&self) -> String {
        format!("rtg-{}-site", self.tag)
    }

    /// A crane's PC's namespace.
    pub fn crane_ns(&self, crane: CraneId) -> String {
        format!("rtg-{}-crane{crane}", self.tag)
    }

    /// `program` to be run in namespace `ns`.
    pub fn command(&self, ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }

    /// `program router run --config CONFIG` in namespace `ns`, logging as
    /// its unit does, waited for until it runs; its index in `children`.
    pub fn start_router(
        &self,
        children: &mut Children,
        program: &Path,
        (ns, config): (&str, &Path),
    ) -> anyhow::Result<usize> {
        crate::site::start_router(
            children,
            self.command(ns, program),
            (&format!("router in {ns}"), config),
        )
    }

    /// The site's router in its namespace and each crane's router in its
    /// PC's, from `site`'s configs; the site router's index.
    pub fn start_routers(
        &self,
        children: &mut Children,
        program: &Path,
        site: &router::site::Site,
    ) -> anyhow::Result<usize> {
        let site_router =
            self.start_router(children, program, (&self.site_ns(), &site.router_config()))?;
        for crane in &self.cranes {
            let config = site.crane_router_config(*crane);
            self.start_router(children, program, (&self.crane_ns(*crane), &config))?;
        }
        Ok(site_router)
    }

    /// Cuts (`up` false) or restores a crane's link to the site: its
    /// site-side interface down or up, as a pulled or replugged cable.
    pub fn set_site_link(&self, crane: CraneId, up: bool) -> anyhow::Result<()> {
        let i = self
            .cranes
            .iter()
            .position(|c| *c == crane)
            .with_context(|| format!("crane {crane} is not in the mesh"))?;
        let (site_end, _) = self.link_names(i + 1);
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.site_ns(), "link", "set", &site_end, state])
    }
}

impl Drop for Mesh {
    fn drop(&mut self) {
        let (_, own_end) = self.link_names(250);
        let _ = ip(&["link", "del", &own_end]);
        // Deleting a namespace deletes the interfaces in it.
        for ns in self.namespaces.drain(..).rev() {
            let _ = ip(&["netns", "del", &ns]);
        }
        // `ip netns add` made /run/netns a mount point of its own: the
        // host is left as it was once no namespace is left in it.
        let empty = std::fs::read_dir("/run/netns").is_ok_and(|mut d| d.next().is_none());
        if empty {
            let _ = Command::new("umount").arg("/run/netns").status();
        }
    }
}
