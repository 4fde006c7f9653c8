//! A Python child speaking JSON lines (the package's test peers in `tests/peers/`), for the
//! interoperability tests: its stdout lines parsed, its stderr kept for failure messages, a
//! hard deadline of its own, and killed and reaped on drop.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use poserefer_test_support::Reaped;
use serde_json::Value;

/// How long any one line from Python may take (generous: two shared cores, other tests).
pub const LINE: Duration = Duration::from_secs(120);

pub struct Py {
    pub child: Reaped,
    stdin: Option<std::process::ChildStdin>,
    lines: mpsc::Receiver<Value>,
    stderr: Arc<Mutex<String>>,
}

impl Py {
    pub fn spawn(mut cmd: Command) -> Self {
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = Reaped(cmd.spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}")));
        let stdin = child.0.stdin.take();
        let out = child.0.stdout.take().unwrap();
        let err = child.0.stderr.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                match serde_json::from_str::<Value>(&line) {
                    Ok(v) => {
                        let _ = tx.send(v);
                    }
                    Err(_) => eprintln!("python: {line}"),
                }
            }
        });
        let stderr = Arc::<Mutex<String>>::default();
        let e2 = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if let Ok(mut s) = e2.lock() {
                    s.push_str(&line);
                    s.push('\n');
                }
            }
        });
        Self {
            child,
            stdin,
            lines,
            stderr,
        }
    }

    pub fn stderr(&self) -> String {
        std::thread::sleep(Duration::from_millis(200));
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// The next JSON line, which must be `event`.
    pub fn expect(&self, event: &str) -> Value {
        let v = self.next();
        assert_eq!(
            v["event"],
            event,
            "python said {v}; stderr:\n{}",
            self.stderr()
        );
        v
    }

    pub fn next(&self) -> Value {
        match self.lines.recv_timeout(LINE) {
            Ok(v) => v,
            Err(_) => panic!(
                "no line from python within {LINE:?}; stderr:\n{}",
                self.stderr()
            ),
        }
    }

    pub fn say(&mut self, line: &str) {
        let Some(stdin) = self.stdin.as_mut() else {
            panic!("python's stdin is closed")
        };
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
    }

    /// Waits for it to exit (after `bye`), up to [`LINE`]; its status must be success.
    pub fn finish(mut self) {
        self.stdin = None;
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(s) = self.child.0.try_wait().unwrap() {
                break s;
            }
            assert!(start.elapsed() < LINE, "python did not exit");
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(
            status.success(),
            "python exited with {status}; stderr:\n{}",
            self.stderr()
        );
    }
}

pub fn u64_of(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not an integer: {v}"))
}
