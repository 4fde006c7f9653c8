//! Access control between hosts, derived from the pipeline's graph ([`crate::stage::GRAPH`]).
//!
//! Zenoh's access control matches the common name of the certificate on the other end of a
//! link (mutual TLS authenticates it), and checks each message by its kind, its direction and
//! its key. Each host's router enforces the rules on its own links:
//!
//! - a **stage** (certificate name = the stage's name) may put, and answer queries for, only
//!   its own output topics (health included), and may subscribe to and query only its inputs;
//!   the router forwards it only its inputs' data and only its outputs' subscriptions;
//! - a **host** (the other host's router, certificate name = the host's name in the launch
//!   file) may carry what the stages the launch file places on it may, and nothing else;
//! - every member may declare only its own liveliness token (a host: its stages') and watch
//!   the namespace's tokens;
//! - anything else, and anyone else (a valid lab certificate with another name), is denied:
//!   the default is deny.
//!
//! Control (`poserefer ctl` to the launcher) never crosses hosts: it is iceoryx2 on the host,
//! so no rule here allows it.

use serde_json::{Value, json};

use crate::names::Namespace;
use crate::stage::GRAPH;

/// What one certificate name may do on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Member {
    /// The certificate's common name.
    pub name: String,
    /// Topics it writes.
    pub outputs: Vec<String>,
    /// Topics it reads.
    pub inputs: Vec<String>,
    /// Stages whose liveliness token it may declare.
    pub alive: Vec<String>,
}

impl Member {
    /// A stage: its outputs and inputs from the graph.
    pub fn stage(stage: &str) -> Self {
        let outputs = GRAPH
            .iter()
            .filter(|(_, w, _)| w.contains(&stage))
            .map(|(t, _, _)| (*t).to_string())
            .collect();
        let inputs = GRAPH
            .iter()
            .filter(|(_, _, r)| r.contains(&stage))
            .map(|(t, _, _)| (*t).to_string())
            .collect();
        Self {
            name: stage.to_string(),
            outputs,
            inputs,
            alive: vec![stage.to_string()],
        }
    }

    /// A host's router: what the stages placed on it may do, together.
    pub fn host(host: &str, stages: &[&str]) -> Self {
        let mut m = Self {
            name: host.to_string(),
            outputs: Vec::new(),
            inputs: Vec::new(),
            alive: Vec::new(),
        };
        for s in stages {
            let s = Self::stage(s);
            m.outputs.extend(s.outputs);
            m.inputs.extend(s.inputs);
            m.alive.extend(s.alive);
        }
        for v in [&mut m.outputs, &mut m.inputs, &mut m.alive] {
            v.sort();
            v.dedup();
        }
        m
    }
}

/// The rules of the members (Zenoh's `access_control` configuration), in namespace `ns`.
pub fn config(ns: &Namespace, members: &[Member]) -> Value {
    let keys =
        |topics: &[String]| -> Vec<String> { topics.iter().map(|t| ns.zenoh_key(t)).collect() };
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for m in members {
        let id = |what: &str| format!("{}/{what}", m.name);
        let mut mine = Vec::new();
        let mut rule = |what: &str, messages: &[&str], flow: &str, key_exprs: Vec<String>| {
            if key_exprs.is_empty() {
                return;
            }
            rules.push(json!({
                "id": id(what),
                "messages": messages,
                "flows": [flow],
                "permission": "allow",
                "key_exprs": key_exprs,
            }));
            mine.push(id(what));
        };
        // Its outputs: it puts and answers queries (in); others subscribe and query (out).
        rule(
            "write",
            &["put", "delete", "declare_queryable", "reply"],
            "ingress",
            keys(&m.outputs),
        );
        rule(
            "be-read",
            &["declare_subscriber", "query"],
            "egress",
            keys(&m.outputs),
        );
        // Its inputs: it subscribes and queries (in); their data and answers come to it (out).
        rule(
            "read",
            &["declare_subscriber", "query"],
            "ingress",
            keys(&m.inputs),
        );
        rule(
            "be-written",
            &["put", "delete", "declare_queryable", "reply"],
            "egress",
            keys(&m.inputs),
        );
        rule(
            "alive",
            &["liveliness_token"],
            "ingress",
            m.alive.iter().map(|s| ns.zenoh_alive(s)).collect(),
        );
        rule(
            "watch",
            &["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            vec![ns.zenoh_alive_all()],
        );
        rule(
            "see-alive",
            &[
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            "egress",
            vec![ns.zenoh_alive_all()],
        );
        subjects.push(json!({"id": m.name, "cert_common_names": [m.name]}));
        policies.push(json!({"rules": mine, "subjects": [m.name]}));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn allowed(c: &Value, who: &str, message: &str, flow: &str, key: &str) -> bool {
        let policy = c["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["subjects"][0] == who);
        let Some(policy) = policy else {
            return false;
        };
        policy["rules"].as_array().unwrap().iter().any(|id| {
            c["rules"].as_array().unwrap().iter().any(|r| {
                r["id"] == *id
                    && r["messages"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|m| m == message)
                    && r["flows"].as_array().unwrap().iter().any(|f| f == flow)
                    && r["key_exprs"].as_array().unwrap().iter().any(|k| k == key)
            })
        })
    }

    #[test]
    fn a_stage_writes_its_outputs_and_reads_its_inputs_only() {
        let ns = Namespace::new("lab").unwrap();
        let c = config(&ns, &[Member::stage("fusion"), Member::stage("affordance")]);
        let key = |t: &str| ns.zenoh_key(t);
        assert!(allowed(&c, "fusion", "put", "ingress", &key("decisions")));
        assert!(allowed(&c, "fusion", "put", "ingress", &key("health")));
        assert!(!allowed(
            &c,
            "fusion",
            "put",
            "ingress",
            &key("pose-scores")
        ));
        assert!(allowed(
            &c,
            "fusion",
            "declare_subscriber",
            "ingress",
            &key("pose-scores")
        ));
        assert!(allowed(&c, "fusion", "put", "egress", &key("pose-scores")));
        assert!(!allowed(&c, "fusion", "put", "egress", &key("pose-frames")));
        assert!(!allowed(
            &c,
            "affordance",
            "put",
            "ingress",
            &key("decisions")
        ));
        assert!(allowed(
            &c,
            "affordance",
            "put",
            "ingress",
            &key("pose-scores")
        ));
        assert!(allowed(
            &c,
            "affordance",
            "liveliness_token",
            "ingress",
            &ns.zenoh_alive("affordance")
        ));
        assert!(!allowed(
            &c,
            "affordance",
            "liveliness_token",
            "ingress",
            &ns.zenoh_alive("fusion")
        ));
        assert!(!allowed(&c, "visitor", "put", "ingress", &key("decisions")));
        assert_eq!(c["default_permission"], "deny");
        assert!(
            !c.to_string().contains("\"control\"") && !c.to_string().contains("**\""),
            "no control topic and no wildcard over the whole space: {c}"
        );
    }

    #[test]
    fn a_host_carries_what_its_stages_may() {
        let ns = Namespace::new("lab").unwrap();
        let ws = Member::host("workstation", &["text-encoder"]);
        assert_eq!(ws.outputs, ["health", "text-scores", "text-scores-end"]);
        let c = config(&ns, &[ws]);
        let key = |t: &str| ns.zenoh_key(t);
        assert!(allowed(
            &c,
            "workstation",
            "put",
            "ingress",
            &key("text-scores")
        ));
        assert!(!allowed(
            &c,
            "workstation",
            "put",
            "ingress",
            &key("decisions")
        ));
        assert!(allowed(&c, "workstation", "put", "egress", &key("cues")));
        assert!(allowed(
            &c,
            "workstation",
            "query",
            "ingress",
            &key("scene")
        ));
    }
}
