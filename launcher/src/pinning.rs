//! Where a process runs on its host: its CPU set and its priority, checked against this host
//! and applied between fork and exec.

use std::process::Command;

use anyhow::Context;

use crate::file::StageEntry;

/// A process's CPU set and priority, checked against this host, applied to it between fork
/// and exec.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pinning {
    cpus: Option<nix::sched::CpuSet>,
    nice: Option<i32>,
}

impl Pinning {
    /// `entry`'s placement on this host: every CPU it names must be one this launcher may run
    /// on, and its nice value in -20..=19.
    pub fn of(entry: &StageEntry) -> anyhow::Result<Self> {
        Self::new(&format!("stage {:?}", entry.name), &entry.cpus, entry.nice)
    }

    /// `cpus` (none: any) and `nice` (none: the launcher's) for what `name` says, checked as
    /// for a stage.
    pub fn new(name: &str, cpus: &[usize], nice: Option<i32>) -> anyhow::Result<Self> {
        if let Some(n) = nice
            && !(-20..=19).contains(&n)
        {
            anyhow::bail!("{name}: nice = {n}: must be in -20..=19");
        }
        if cpus.is_empty() {
            return Ok(Self { cpus: None, nice });
        }
        let usable = Self::usable_cpus()?;
        let mut set = nix::sched::CpuSet::new();
        for &c in cpus {
            if !usable.contains(&c) {
                anyhow::bail!(
                    "{name}: cpus: CPU {c} is not one this host lets the launcher use \
                     (it may use {usable:?})"
                );
            }
            set.set(c)
                .with_context(|| format!("{name}: cpus: CPU {c}"))?;
        }
        Ok(Self {
            cpus: Some(set),
            nice,
        })
    }

    /// The CPUs this process may run on.
    pub fn usable_cpus() -> anyhow::Result<Vec<usize>> {
        let mine = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
            .context("reading this process's CPU set")?;
        Ok((0..nix::sched::CpuSet::count())
            .filter(|&c| mine.is_set(c).unwrap_or(false))
            .collect())
    }

    /// Makes `cmd`'s process start placed.
    pub fn apply_to(self, cmd: &mut Command) {
        // SAFETY: `apply` makes async-signal-safe calls only, as `pre_exec` requires.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(move || self.apply());
        }
    }

    /// Applies it to the calling process. Only async-signal-safe calls: it runs in the child
    /// between fork and exec.
    pub(crate) fn apply(&self) -> std::io::Result<()> {
        if let Some(set) = &self.cpus {
            nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), set)
                .map_err(std::io::Error::from)?;
        }
        if let Some(n) = self.nice {
            // SAFETY: setpriority only reads its arguments; `who` = 0 is the calling process.
            if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, n) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        Ok(())
    }

    /// "cpus [1], nice 5", for messages.
    pub(crate) fn describe(entry: &StageEntry) -> String {
        let mut parts = Vec::new();
        if !entry.cpus.is_empty() {
            parts.push(format!("cpus {:?}", entry.cpus));
        }
        if let Some(n) = entry.nice {
            parts.push(format!("nice {n}"));
        }
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn entry(cpus: Vec<usize>, nice: Option<i32>) -> StageEntry {
        StageEntry {
            cpus,
            nice,
            ..StageEntry::named("fusion")
        }
    }

    #[test]
    fn a_cpu_this_host_does_not_give_or_a_nice_out_of_range_is_refused_by_name() {
        let e = Pinning::of(&entry(vec![1000], None))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"fusion\"") && e.contains("CPU 1000"), "{e}");
        let e = Pinning::of(&entry(Vec::new(), Some(25)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"fusion\"") && e.contains("nice = 25"), "{e}");
    }

    /// A child placed by `p` (a `sleep`), seen from /proc: its CPU list and its nice value.
    fn placed_child(p: Pinning) -> (String, i32) {
        let mut cmd = Command::new("sleep");
        cmd.arg("5");
        p.apply_to(&mut cmd);
        let mut child = poserefer_test_support::Reaped(cmd.spawn().unwrap());
        let placed = poserefer_test_support::placement_of(child.0.id()).unwrap();
        child.kill_and_reap();
        placed
    }

    #[test]
    fn a_placed_stage_runs_on_its_cpus_at_its_priority() {
        let p = Pinning::of(&entry(vec![0], Some(7))).unwrap();
        let (cpus, nice) = placed_child(p);
        assert_eq!(cpus, "0");
        assert_eq!(nice, 7);
        // Unplaced: the launcher's own.
        let (_, nice) = placed_child(Pinning::default());
        let (_, ours) = poserefer_test_support::placement_of(std::process::id()).unwrap();
        assert_eq!(nice, ours);
    }
}
