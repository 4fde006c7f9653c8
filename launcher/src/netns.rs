//! Two "hosts" on one machine: network namespaces joined by a veth pair, with addresses in a
//! /30 of the 10/8 private range that exists only inside them. Needs root and iproute2; the
//! namespaces (and with them the veth pair) are removed on drop, also when a run or a test
//! fails. `poserefer faults` across hosts and the tests make their hosts with it.
//!
//! A process killed by a signal drops nothing, so a namespace's name carries the full id of
//! the process that made it (`TAGa-PID-N`), and making a pair first removes the pairs of
//! processes that have ended: a leftover lasts until the next pair is made, not forever.

use std::process::Command;

/// Two namespaces `a` and `b`, linked, each with loopback up.
#[derive(Debug)]
pub struct HostPair {
    pub a: String,
    pub b: String,
    pub ip_a: String,
    pub ip_b: String,
    /// The veth ends, in `a` and in `b`.
    pub link_a: String,
    pub link_b: String,
}

/// Runs `ip ARGS`; its failure as text.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl HostPair {
    /// Makes the pair, after removing the pairs that ended processes left behind. Names
    /// start with `tag` (two or three letters) and carry this process's id and a count, so
    /// parallel tests and runs do not meet.
    pub fn create(tag: &str) -> Result<Self, String> {
        use std::sync::atomic::{AtomicU32, Ordering};
        static NEXT: AtomicU32 = AtomicU32::new(0);
        sweep_ended();
        let pid = std::process::id();
        let n = NEXT.fetch_add(1, Ordering::Relaxed) % 8;
        let (a, b) = (format!("{tag}a-{pid}-{n}"), format!("{tag}b-{pid}-{n}"));
        // A /30 chosen per (pid, n), so parallel pairs differ.
        let id = (pid % 10_000) * 8 + n;
        let (o2, o3) = ((id / 64) % 256, (id % 64) * 4);
        // Interface names have at most 15 bytes: TAG + "va" + up to 7 digits of pid + N.
        let pair = Self {
            ip_a: format!("10.{o2}.{o3}.1"),
            ip_b: format!("10.{o2}.{o3}.2"),
            link_a: format!("{tag}va{pid}{n}"),
            link_b: format!("{tag}vb{pid}{n}"),
            a,
            b,
        };
        // From here on, drop removes whatever was made.
        ip(&["netns", "add", &pair.a])?;
        ip(&["netns", "add", &pair.b])?;
        let (a, b, va, vb) = (&pair.a, &pair.b, &pair.link_a, &pair.link_b);
        ip(&[
            "link", "add", va, "netns", a, "type", "veth", "peer", "name", vb, "netns", b,
        ])?;
        ip(&[
            "-n",
            a,
            "addr",
            "add",
            &format!("{}/30", pair.ip_a),
            "dev",
            va,
        ])?;
        ip(&[
            "-n",
            b,
            "addr",
            "add",
            &format!("{}/30", pair.ip_b),
            "dev",
            vb,
        ])?;
        for (ns, link) in [(a, va), (b, vb)] {
            ip(&["-n", ns, "link", "set", link, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(pair)
    }

    /// `ip netns exec NS PROGRAM`: a command that runs `program` inside namespace `ns`.
    pub fn exec(ns: &str, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }

    /// `command` as it is, run inside namespace `ns` (`ip netns exec NS ...`): its program,
    /// arguments, environment, directory and standard input, which the caller may still set.
    pub fn wrap(ns: &str, command: &Command) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns])
            .arg(command.get_program())
            .args(command.get_args());
        for (k, v) in command.get_envs() {
            match v {
                Some(v) => c.env(k, v),
                None => c.env_remove(k),
            };
        }
        if let Some(d) = command.get_current_dir() {
            c.current_dir(d);
        }
        c
    }

    /// Takes the link down (both ends) or brings it up: a network partition and its end.
    pub fn set_link(&self, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.a, "link", "set", &self.link_a, state])?;
        ip(&["-n", &self.b, "link", "set", &self.link_b, state])
    }
}

/// The id of the process that made namespace `name`, when `name` is one of ours
/// (`TAGa-PID-N` or `TAGb-PID-N`).
pub fn maker_of(name: &str) -> Option<u32> {
    let mut parts = name.rsplitn(3, '-');
    let n = parts.next()?;
    let pid = parts.next()?;
    let head = parts.next()?;
    let tag_ok = head.len() >= 2
        && (head.ends_with('a') || head.ends_with('b'))
        && head.bytes().all(|c| c.is_ascii_lowercase());
    (tag_ok && n.len() == 1 && n.bytes().all(|c| c.is_ascii_digit()))
        .then(|| pid.parse().ok())
        .flatten()
}

/// Removes the namespaces of ours whose maker is no longer running (it was killed before it
/// could drop them). Best effort: a namespace that cannot be listed or removed stays.
pub fn sweep_ended() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        // `ip netns list` prints `NAME` or `NAME (id: K)`.
        let name = line.split_whitespace().next().unwrap_or_default();
        if let Some(pid) = maker_of(name)
            && !std::path::Path::new(&format!("/proc/{pid}")).exists()
        {
            let _ = ip(&["netns", "del", name]);
        }
    }
}

impl Drop for HostPair {
    fn drop(&mut self) {
        for n in [&self.a, &self.b] {
            let _ = ip(&["netns", "del", n]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_namespace_of_ours_names_its_maker_and_no_other_does() {
        assert_eq!(maker_of("pfa-4194304-7"), Some(4_194_304));
        assert_eq!(maker_of("xpb-12-0"), Some(12));
        // Not ours: a user's namespace, an old-style name, a bad count or tag.
        for name in [
            "lab",
            "pfa12",
            "pfa-12",
            "pfa-12-10",
            "pfc-12-0",
            "PFa-12-0",
            "a-12-0",
        ] {
            assert_eq!(maker_of(name), None, "{name}");
        }
    }
}
