//! The supervisor's decisions, apart from the processes: a pure state machine per stage,
//! given the stage's exits, its policy and its history, and the time (passed in as an
//! [`Instant`], never read here), saying what comes next. The code that spawns, reaps and
//! signals processes ([`crate::launch`]) asks it and does what it says; the tests below drive
//! it with made-up exits and times.
//!
//! - A stage that started is `Running`; when it exits, [`Supervision::exited`] decides:
//!   start it again after a back-off (`backoff_s`, doubling per failure in a row, at most
//!   `backoff_max_s`), hold it down, or end the launch (it failed more than `max_restarts`
//!   times in a row; it failed, is not restarted, and an `--until-done` run cannot complete
//!   without it; or it is the scorer and it finished an `--until-done` run).
//! - A stage that exits with [`EXIT_CONFIG`] (78, sysexits' `EX_CONFIG`: its settings were
//!   refused) is never started again: the same settings would be refused again. Under
//!   `--until-done` the launch ends; otherwise it stays down until `ctl start` gives it
//!   settings it takes.
//! - A success resets the count of failures in a row.
//! - An external stage is not started by the launcher at all: its [`Presence`] follows what
//!   the bus says of it (its node or liveliness token, its heartbeats).

use std::process::ExitStatus;
use std::time::{Duration, Instant};

pub use poserefer_runtime::stage::EXIT_CONFIG;

use crate::file::{Defaults, Restart, StageEntry};

/// How a stage's process ended, as the supervisor sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// Exit code 0.
    Success,
    /// Exit code [`EXIT_CONFIG`]: its settings were refused.
    ConfigRefused,
    /// Any other exit code, or a signal.
    Failure,
}

impl Exit {
    pub fn of(status: &ExitStatus) -> Self {
        match status.code() {
            Some(0) => Exit::Success,
            Some(c) if c == i32::from(EXIT_CONFIG) => Exit::ConfigRefused,
            _ => Exit::Failure,
        }
    }
}

/// A stage's restart policy and back-off, from its entry and the file's defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    pub restart: Restart,
    pub backoff: Duration,
    pub backoff_max: Duration,
    pub max_restarts: u32,
}

impl Policy {
    /// `entry`'s policy (its own `restart`, or the defaults').
    pub fn of(defaults: &Defaults, entry: &StageEntry) -> Self {
        Self {
            restart: entry.restart.unwrap_or(defaults.restart),
            backoff: Duration::from_secs_f64(defaults.backoff_s),
            backoff_max: Duration::from_secs_f64(defaults.backoff_max_s),
            max_restarts: defaults.max_restarts,
        }
    }

    /// Whether an exit of this kind is followed by a restart.
    fn restarts(&self, exit: Exit) -> bool {
        match (self.restart, exit) {
            (_, Exit::ConfigRefused) | (Restart::Never, _) => false,
            (Restart::OnFailure, e) => e == Exit::Failure,
            (Restart::Always, _) => true,
        }
    }

    /// The delay before the restart that follows `failures` failures in a row (the first
    /// after `backoff`, then doubling, at most `backoff_max`).
    pub fn backoff_after(&self, failures: u32) -> Duration {
        let doublings = failures.saturating_sub(1).min(30);
        self.backoff
            .saturating_mul(1u32 << doublings)
            .min(self.backoff_max)
    }
}

/// What the stage is for the run: whether the run ends when it finishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Role {
    /// The launch was asked to end once every reference has its decision (`--until-done`).
    pub until_done: bool,
    /// This stage is the one that says so by exiting 0 (the scorer).
    pub says_done: bool,
}

/// Why a launch ends because of a stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The scorer finished an `--until-done` run: every reference has its decision.
    Done,
    /// It failed more than `max_restarts` times in a row.
    GaveUp { failures: u32 },
    /// Its settings were refused, and an `--until-done` run cannot complete without it.
    Refused,
    /// It failed, its policy does not restart it, and an `--until-done` run cannot complete
    /// without it.
    Stranded { policy: Restart },
}

impl End {
    /// Whether the launch ends well.
    pub fn success(&self) -> bool {
        matches!(self, End::Done)
    }
}

/// What follows a stage's exit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next {
    /// Start it again at `at`, `backoff` from the exit.
    Restart { at: Instant, backoff: Duration },
    /// Leave it down (its policy does not restart it); the launch goes on.
    Hold,
    /// Leave it down: its settings were refused, and the same would be refused again. The
    /// launch goes on; `ctl start STAGE --set ...` may start it with others.
    Refuse,
    /// End the launch.
    End(End),
}

/// Where a supervised stage stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// To be started at this time.
    Due(Instant),
    Running,
    /// Not to be started (stopped by `ctl stop`, done, or refused) until `ctl start`.
    Held,
}

/// One supervised stage's policy and history: what the launcher does next with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Supervision {
    policy: Policy,
    role: Role,
    state: State,
    /// Failures in a row (reset by a success and by `ctl start`/`restart`).
    failures: u32,
    /// How many times it was started.
    starts: u32,
}

impl Supervision {
    /// A stage to start at `now`.
    pub fn new(policy: Policy, role: Role, now: Instant) -> Self {
        Self {
            policy,
            role,
            state: State::Due(now),
            failures: 0,
            starts: 0,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn failures(&self) -> u32 {
        self.failures
    }

    pub fn starts(&self) -> u32 {
        self.starts
    }

    /// Whether it is to be started at `now`.
    pub fn is_due(&self, now: Instant) -> bool {
        matches!(self.state, State::Due(t) if now >= t)
    }

    /// Its process started.
    pub fn started(&mut self) {
        self.state = State::Running;
        self.starts += 1;
    }

    /// Its process exited at `now` with `exit`: what comes next (and it is so).
    pub fn exited(&mut self, exit: Exit, now: Instant) -> Next {
        if exit == Exit::Success && self.role.until_done && self.role.says_done {
            self.state = State::Held;
            return Next::End(End::Done);
        }
        self.failures = match exit {
            Exit::Success => 0,
            Exit::Failure | Exit::ConfigRefused => self.failures + 1,
        };
        let next = if exit == Exit::ConfigRefused {
            if self.role.until_done {
                Next::End(End::Refused)
            } else {
                Next::Refuse
            }
        } else if self.policy.restarts(exit) {
            if self.failures > self.policy.max_restarts {
                Next::End(End::GaveUp {
                    failures: self.failures,
                })
            } else {
                let backoff = self.policy.backoff_after(self.failures);
                Next::Restart {
                    at: now + backoff,
                    backoff,
                }
            }
        } else if exit == Exit::Failure && self.role.until_done {
            // Nothing will decide what this stage was for: the run cannot complete.
            Next::End(End::Stranded {
                policy: self.policy.restart,
            })
        } else {
            Next::Hold
        };
        self.state = match next {
            Next::Restart { at, .. } => State::Due(at),
            _ => State::Held,
        };
        next
    }

    /// `ctl stop`: down, and not started again.
    pub fn hold(&mut self) {
        self.state = State::Held;
    }

    /// Stopped by the launcher, not failed, to restart with the rest of a batch run at `at`
    /// (see [`restarts_the_run`]); a stage held (stopped by `ctl stop`, refused) stays held.
    /// Whether it is due again.
    pub fn restart_with(&mut self, at: Instant) -> bool {
        if self.state == State::Held {
            return false;
        }
        self.state = State::Due(at);
        true
    }

    /// `ctl start` or `ctl restart`: started now, with a clean record of failures.
    pub fn start_now(&mut self, now: Instant) {
        self.failures = 0;
        self.state = State::Due(now);
    }
}

/// Whether `failed`, about to be restarted, restarts the whole run with it: in a batch run
/// (speed 0) every stage of the run ([`restarted_with_the_run`]) is stopped and started again
/// with it, and the replays go back to the first recording fusion has not decided whole.
/// Nothing then depends on what the dead process held (its queues, its half-joined windows),
/// which a writer going on without it would lose, and which at full speed no topic's history
/// covers. The scorer and the recorder keep what they have and take the rest as it comes; a
/// failed scorer also restarts the run, from the start, since the decisions that were on
/// their way to it are in no file (see [`forgets_what_fusion_decided`]). A real-time run
/// restarts the failed stage alone, which the topics' history covers.
pub fn restarts_the_run(batch: bool, failed: &str) -> bool {
    batch && failed != poserefer_runtime::stage::name::RECORDER
}

/// Whether a batch run restarted because `failed` failed starts over from its first
/// recording, fusion forgetting what it decided: when the scorer failed. What fusion sent
/// the dead scorer (up to its queues, a few hundred decisions) is lost with it, and fusion
/// would not decide those again; the scorer's decisions file is what was delivered, and the
/// new scorer reads it and counts a decision it already has as a repeat.
pub fn forgets_what_fusion_decided(failed: &str) -> bool {
    failed == poserefer_runtime::stage::name::SCORER
}

/// Whether `stage` is stopped and started again in a batch run's restart: the pipeline's
/// stages, not its observers (the scorer, the recorder), which keep what they have.
pub fn restarted_with_the_run(stage: &str) -> bool {
    use poserefer_runtime::stage::name::{RECORDER, SCORER};
    stage != SCORER && stage != RECORDER
}

/// An external stage's presence, as the launcher shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// Not seen yet.
    Waiting,
    Up,
    /// Was up, is not now.
    Gone,
}

impl Seen {
    pub fn as_str(&self) -> &'static str {
        match self {
            Seen::Waiting => "waiting",
            Seen::Up => "up",
            Seen::Gone => "gone",
        }
    }
}

/// A change of an external stage's presence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    Came,
    Went,
    /// Another process of it took over before it was missed: restarted within
    /// [`HEARD_WITHIN`], or a second process speaking for the same stage.
    CameAgain,
}

/// How long after its last heartbeat an external stage whose node (or liveliness token) is not
/// seen still counts as present: fusion's `rejoin_grace_ms` (1 s), so that a stage seen by its
/// heartbeats alone (a foreign process whose node has another name) is gone within a second of
/// its last one, when fusion stops waiting for it too.
pub const HEARD_WITHIN: Duration = Duration::from_secs(1);

/// The presence of a stage the launcher does not start.
///
/// The rule: it is present while either sign of it is there, its iceoryx2 node
/// `poserefer/<ns>/<stage>` on this host (or, for a stage on a host reached through this
/// host's router, its Zenoh liveliness token `poserefer/<ns>/alive/<stage>`) is alive, or a
/// health message of it came within [`HEARD_WITHIN`]; it is gone once neither is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Presence {
    seen: Seen,
    alive: bool,
    heard: Option<Instant>,
    /// The process id its last health message gave.
    pid: u32,
    /// How many times it came.
    came: u32,
    /// Whether its health messages gave another process id while it was up.
    replaced: bool,
}

impl Default for Presence {
    fn default() -> Self {
        Self::new()
    }
}

impl Presence {
    pub fn new() -> Self {
        Self {
            seen: Seen::Waiting,
            alive: false,
            heard: None,
            pid: 0,
            came: 0,
            replaced: false,
        }
    }

    pub fn seen(&self) -> Seen {
        self.seen
    }

    /// Its process id, from its last health message (0: never heard).
    pub fn pid(&self) -> u32 {
        self.pid
    }

    pub fn came(&self) -> u32 {
        self.came
    }

    /// Whether its node (or liveliness token) is alive.
    pub fn set_alive(&mut self, alive: bool) {
        self.alive = alive;
    }

    /// A health message of it, from process `pid`, came at `now`.
    pub fn heard(&mut self, pid: u32, now: Instant) {
        self.heard = Some(now);
        // A message without a process id (0) says nothing about which process sent it.
        if self.seen == Seen::Up && self.pid != 0 && pid != 0 && pid != self.pid {
            self.replaced = true;
        }
        self.pid = pid;
    }

    /// Applies the rule at `now`: the change, if its presence changed.
    pub fn update(&mut self, now: Instant) -> Option<Change> {
        let present = self.alive
            || self
                .heard
                .is_some_and(|t| now.saturating_duration_since(t) <= HEARD_WITHIN);
        let replaced = std::mem::take(&mut self.replaced);
        match (self.seen, present) {
            (Seen::Waiting | Seen::Gone, true) => {
                self.seen = Seen::Up;
                self.came += 1;
                Some(Change::Came)
            }
            (Seen::Up, true) if replaced => {
                self.came += 1;
                Some(Change::CameAgain)
            }
            (Seen::Up, false) => {
                self.seen = Seen::Gone;
                Some(Change::Went)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy(restart: Restart) -> Policy {
        Policy {
            restart,
            backoff: Duration::from_millis(100),
            backoff_max: Duration::from_millis(500),
            max_restarts: 3,
        }
    }

    fn started(restart: Restart, role: Role, t0: Instant) -> Supervision {
        let mut s = Supervision::new(policy(restart), role, t0);
        assert!(s.is_due(t0));
        s.started();
        s
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn each_policy_restarts_what_it_says() {
        let t0 = Instant::now();
        let t = t0 + ms(1000);
        for (restart, success, failure) in [
            (Restart::Never, false, false),
            (Restart::OnFailure, false, true),
            (Restart::Always, true, true),
        ] {
            for (exit, want) in [(Exit::Success, success), (Exit::Failure, failure)] {
                let mut s = started(restart, Role::default(), t0);
                let next = s.exited(exit, t);
                let restarted = matches!(next, Next::Restart { .. });
                assert_eq!(restarted, want, "{restart:?} after {exit:?}: {next:?}");
                if !restarted {
                    assert_eq!(next, Next::Hold, "{restart:?} after {exit:?}");
                    assert_eq!(s.state(), State::Held);
                    assert!(!s.is_due(t + ms(60_000)));
                }
            }
        }
    }

    #[test]
    fn the_back_off_doubles_per_failure_in_a_row_up_to_its_cap() {
        let t0 = Instant::now();
        let mut s = started(Restart::Always, Role::default(), t0);
        s.policy.max_restarts = 10;
        let mut now = t0;
        let mut delays = Vec::new();
        for _ in 0..6 {
            now += ms(1000);
            let Next::Restart { at, backoff } = s.exited(Exit::Failure, now) else {
                panic!("not restarted");
            };
            assert_eq!(at, now + backoff);
            // Due at its time, not before.
            assert!(!s.is_due(at - ms(1)) && s.is_due(at));
            s.started();
            delays.push(backoff.as_millis());
        }
        assert_eq!(delays, [100, 200, 400, 500, 500, 500]);
    }

    #[test]
    fn more_failures_in_a_row_than_max_restarts_end_the_launch() {
        let t0 = Instant::now();
        let mut s = started(Restart::OnFailure, Role::default(), t0);
        for i in 1..=3 {
            assert!(
                matches!(s.exited(Exit::Failure, t0), Next::Restart { .. }),
                "failure {i}"
            );
            s.started();
        }
        let next = s.exited(Exit::Failure, t0);
        assert_eq!(next, Next::End(End::GaveUp { failures: 4 }));
        assert!(!End::GaveUp { failures: 4 }.success());
    }

    #[test]
    fn a_success_resets_the_failures_in_a_row() {
        let t0 = Instant::now();
        let mut s = started(Restart::Always, Role::default(), t0);
        for _ in 0..3 {
            s.exited(Exit::Failure, t0);
            s.started();
        }
        assert_eq!(s.failures(), 3);
        // A success in between: the count starts again, and so does the back-off.
        let next = s.exited(Exit::Success, t0);
        assert_eq!(s.failures(), 0);
        assert_eq!(
            next,
            Next::Restart {
                at: t0 + ms(100),
                backoff: ms(100)
            }
        );
        s.started();
        for _ in 0..3 {
            assert!(matches!(s.exited(Exit::Failure, t0), Next::Restart { .. }));
            s.started();
        }
        assert_eq!(s.failures(), 3);
        // `ctl start` clears it too.
        s.start_now(t0);
        assert_eq!(s.failures(), 0);
        assert!(s.is_due(t0));
    }

    #[test]
    fn a_configuration_error_is_refused_at_once_never_restarted() {
        let t0 = Instant::now();
        use std::os::unix::process::ExitStatusExt;
        // As wait(2) reports them: exit code 78, 0, 1, and SIGKILL.
        assert_eq!(
            Exit::of(&ExitStatus::from_raw(78 << 8)),
            Exit::ConfigRefused
        );
        assert_eq!(Exit::of(&ExitStatus::from_raw(0)), Exit::Success);
        assert_eq!(Exit::of(&ExitStatus::from_raw(1 << 8)), Exit::Failure);
        assert_eq!(Exit::of(&ExitStatus::from_raw(9)), Exit::Failure);
        for restart in [Restart::Never, Restart::OnFailure, Restart::Always] {
            // The launch goes on without it...
            let mut s = started(restart, Role::default(), t0);
            assert_eq!(
                s.exited(Exit::ConfigRefused, t0),
                Next::Refuse,
                "{restart:?}"
            );
            assert_eq!(s.state(), State::Held);
            assert!(!s.is_due(t0 + ms(3_600_000)));
            // ... but a run that must complete cannot: it ends at the first refusal, with
            // no restart in between.
            let mut s = started(
                restart,
                Role {
                    until_done: true,
                    says_done: false,
                },
                t0,
            );
            assert_eq!(
                s.exited(Exit::ConfigRefused, t0),
                Next::End(End::Refused),
                "{restart:?}"
            );
            assert_eq!(s.starts(), 1);
        }
    }

    #[test]
    fn the_scorer_finishing_ends_an_until_done_run_and_a_stranded_failure_ends_it_too() {
        let t0 = Instant::now();
        let scorer = Role {
            until_done: true,
            says_done: true,
        };
        let mut s = started(Restart::OnFailure, scorer, t0);
        assert_eq!(s.exited(Exit::Success, t0), Next::End(End::Done));
        assert!(End::Done.success());
        // Without --until-done, the scorer's exit is any stage's.
        let mut s = started(Restart::OnFailure, Role::default(), t0);
        assert_eq!(s.exited(Exit::Success, t0), Next::Hold);
        // A failed stage its policy leaves down: an until-done run cannot complete.
        let other = Role {
            until_done: true,
            says_done: false,
        };
        let mut s = started(Restart::Never, other, t0);
        assert_eq!(
            s.exited(Exit::Failure, t0),
            Next::End(End::Stranded {
                policy: Restart::Never
            })
        );
        // A success of such a stage is not a failure of the run.
        let mut s = started(Restart::Never, other, t0);
        assert_eq!(s.exited(Exit::Success, t0), Next::Hold);
    }

    #[test]
    fn a_batch_run_restarts_whole_when_a_stage_of_it_fails() {
        assert!(restarts_the_run(true, "affordance"));
        assert!(restarts_the_run(true, "pose-replay"));
        assert!(restarts_the_run(true, "scorer"));
        assert!(!restarts_the_run(true, "recorder"));
        assert!(forgets_what_fusion_decided("scorer"));
        assert!(!forgets_what_fusion_decided("fusion"));
        assert!(!restarts_the_run(false, "affordance"));
        let t0 = Instant::now();
        // A running stage stopped for the restart is due again, its failures untouched.
        let mut s = started(Restart::OnFailure, Role::default(), t0);
        s.exited(Exit::Failure, t0);
        s.started();
        assert!(s.restart_with(t0 + ms(100)));
        assert_eq!(s.state(), State::Due(t0 + ms(100)));
        assert_eq!(s.failures(), 1);
        assert!(!s.is_due(t0 + ms(99)) && s.is_due(t0 + ms(100)));
        // One held by `ctl stop` stays down.
        let mut held = started(Restart::OnFailure, Role::default(), t0);
        held.hold();
        assert!(!held.restart_with(t0));
        assert_eq!(held.state(), State::Held);
    }

    #[test]
    fn ctl_stop_holds_a_stage_and_start_makes_it_due_now() {
        let t0 = Instant::now();
        let mut s = started(Restart::Always, Role::default(), t0);
        s.hold();
        assert!(!s.is_due(t0 + ms(10_000)));
        let t1 = t0 + ms(20_000);
        s.start_now(t1);
        assert!(s.is_due(t1));
        s.started();
        assert_eq!((s.state(), s.starts()), (State::Running, 2));
    }

    #[test]
    fn an_external_stage_waits_comes_goes_and_comes_again() {
        let t0 = Instant::now();
        let mut p = Presence::new();
        assert_eq!(p.seen(), Seen::Waiting);
        assert_eq!(p.update(t0), None);
        assert_eq!(p.update(t0 + ms(60_000)), None, "waits as long as it takes");
        // Its node appears.
        p.set_alive(true);
        assert_eq!(p.update(t0), Some(Change::Came));
        assert_eq!((p.seen(), p.came()), (Seen::Up, 1));
        assert_eq!(p.update(t0 + ms(10)), None);
        // Its node goes, and it is not heard: gone at once.
        p.set_alive(false);
        assert_eq!(p.update(t0 + ms(20)), Some(Change::Went));
        assert_eq!(p.seen(), Seen::Gone);
        assert_eq!(p.update(t0 + ms(30)), None);
        // Back.
        p.set_alive(true);
        assert_eq!(p.update(t0 + ms(40)), Some(Change::Came));
        assert_eq!(p.came(), 2);
    }

    #[test]
    fn an_external_stage_seen_by_its_heartbeats_alone_is_up_until_they_stop() {
        let t0 = Instant::now();
        let mut p = Presence::new();
        p.heard(4242, t0);
        assert_eq!(p.update(t0), Some(Change::Came));
        assert_eq!(p.pid(), 4242);
        // Heartbeats every 50 ms keep it up.
        for i in 1..=20 {
            p.heard(4242, t0 + ms(50 * i));
            assert_eq!(p.update(t0 + ms(50 * i)), None);
        }
        let last = t0 + ms(1000);
        // Up to HEARD_WITHIN after the last one, then gone.
        assert_eq!(p.update(last + HEARD_WITHIN), None);
        assert_eq!(p.update(last + HEARD_WITHIN + ms(1)), Some(Change::Went));
        // Its node alive holds it up without heartbeats (a stage at full speed, held back).
        p.set_alive(true);
        assert_eq!(p.update(last + ms(60_000)), Some(Change::Came));
        assert_eq!(p.update(last + ms(120_000)), None);
    }

    /// A source restarted faster than it can be missed is still a coming: its health
    /// messages give a new process id.
    #[test]
    fn an_external_stage_restarted_within_the_grace_came_again() {
        let t0 = Instant::now();
        let mut p = Presence::new();
        p.set_alive(true);
        p.heard(100, t0);
        assert_eq!(p.update(t0), Some(Change::Came));
        p.heard(100, t0 + ms(200));
        assert_eq!(p.update(t0 + ms(200)), None);
        // The new process speaks 300 ms after the old one's last word; its node was never
        // missed.
        p.heard(101, t0 + ms(500));
        assert_eq!(p.update(t0 + ms(500)), Some(Change::CameAgain));
        assert_eq!((p.came(), p.pid(), p.seen()), (2, 101, Seen::Up));
        p.heard(101, t0 + ms(700));
        assert_eq!(p.update(t0 + ms(700)), None);
        // A health message without a process id is not a new process.
        p.heard(0, t0 + ms(800));
        assert_eq!(p.update(t0 + ms(800)), None);
        p.heard(101, t0 + ms(900));
        assert_eq!(p.update(t0 + ms(900)), None);
        // A process id first heard while it was away is an ordinary coming, counted once.
        p.set_alive(false);
        assert_eq!(p.update(t0 + ms(5_000)), Some(Change::Went));
        p.heard(102, t0 + ms(6_000));
        assert_eq!(p.update(t0 + ms(6_000)), Some(Change::Came));
        assert_eq!(p.came(), 3);
    }
}
