//! Which transport an edge uses, from where its two ends run: iceoryx2 when both stages are on
//! one host, Zenoh otherwise. A stage's code is the same either way; the launch file's
//! placement decides.

use std::collections::BTreeMap;

/// The two transports (and raw TCP, which only the benchmark uses as a floor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    Iceoryx2,
    Zenoh,
    Tcp,
}

impl Transport {
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Zenoh => "zenoh",
            Transport::Tcp => "tcp",
        }
    }
}

/// Where each stage runs: stage name -> host name (as in the launch file).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Placement {
    hosts: BTreeMap<String, String>,
}

impl Placement {
    pub fn new() -> Self {
        Self::default()
    }

    /// Places `stage` on `host`.
    pub fn with(mut self, stage: &str, host: &str) -> Self {
        self.hosts.insert(stage.to_owned(), host.to_owned());
        self
    }

    pub fn host_of(&self, stage: &str) -> Option<&str> {
        self.hosts.get(stage).map(String::as_str)
    }

    /// The transport of the edge `writer -> reader`; `None` when either is not placed.
    pub fn edge(&self, writer: &str, reader: &str) -> Option<Transport> {
        let (w, r) = (self.host_of(writer)?, self.host_of(reader)?);
        Some(if w == r {
            Transport::Iceoryx2
        } else {
            Transport::Zenoh
        })
    }

    /// The transports a writer must publish on to reach all of `readers` (a writer with
    /// readers on its own host and elsewhere publishes on both).
    pub fn writer_transports(&self, writer: &str, readers: &[&str]) -> Vec<Transport> {
        let mut out: Vec<Transport> = readers
            .iter()
            .filter_map(|r| self.edge(writer, r))
            .collect();
        out.sort_by_key(|t| t.as_str());
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_follow_hosts() {
        let p = Placement::new()
            .with("pose-replay", "a")
            .with("affordance", "a")
            .with("text-encoder", "b")
            .with("fusion", "b");
        assert_eq!(
            p.edge("pose-replay", "affordance"),
            Some(Transport::Iceoryx2)
        );
        assert_eq!(p.edge("affordance", "fusion"), Some(Transport::Zenoh));
        assert_eq!(p.edge("affordance", "nowhere"), None);
        assert_eq!(
            p.writer_transports("pose-replay", &["affordance", "text-encoder"]),
            vec![Transport::Iceoryx2, Transport::Zenoh]
        );
    }
}
