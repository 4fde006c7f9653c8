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
//! - a topic's rules cover its key space of Zenoh's advanced publisher and subscriber too
//!   (`<key>/@adv/**`: the publisher's cache, liveliness token and heartbeat, the
//!   subscriber's recovery queries), with the same directions;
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
    // A topic's key, and the key space under it of Zenoh's advanced publisher and subscriber
    // (`<key>/@adv/...`; `crate::zen`). A verbatim chunk such as `@adv` is matched only by
    // itself, so `<key>/**` would not cover it.
    let keys = |topics: &[String]| -> Vec<String> {
        topics
            .iter()
            .flat_map(|t| {
                let k = ns.zenoh_key(t);
                [format!("{k}/@adv/**"), k]
            })
            .collect()
    };
    // The advanced key spaces alone, for the liveliness rules (a publisher's token).
    let adv = |topics: &[String]| -> Vec<String> {
        topics
            .iter()
            .map(|t| format!("{}/@adv/**", ns.zenoh_key(t)))
            .collect()
    };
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
        // Its outputs' publishers say they are there (advanced publishers' tokens), and its
        // inputs' subscribers look for them.
        rule(
            "announce",
            &["liveliness_token"],
            "ingress",
            adv(&m.outputs),
        );
        rule(
            "be-found",
            &["liveliness_query", "declare_liveliness_subscriber"],
            "egress",
            adv(&m.outputs),
        );
        rule(
            "find",
            &["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            adv(&m.inputs),
        );
        rule(
            "see-writers",
            &["liveliness_token"],
            "egress",
            adv(&m.inputs),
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
            !c.to_string().contains("\"control\""),
            "no control topic: {c}"
        );
        // The advanced publisher's and subscriber's key space of a topic goes with the topic.
        let adv = |t: &str| format!("{}/@adv/**", key(t));
        for (who, msg, flow, topic, want) in [
            ("fusion", "declare_queryable", "ingress", "decisions", true),
            ("fusion", "put", "ingress", "decisions", true),
            ("fusion", "liveliness_token", "ingress", "decisions", true),
            ("fusion", "query", "ingress", "pose-scores", true),
            (
                "fusion",
                "declare_subscriber",
                "ingress",
                "pose-scores",
                true,
            ),
            (
                "fusion",
                "declare_liveliness_subscriber",
                "ingress",
                "pose-scores",
                true,
            ),
            ("fusion", "put", "ingress", "pose-scores", false),
            (
                "fusion",
                "declare_queryable",
                "ingress",
                "pose-scores",
                false,
            ),
            (
                "fusion",
                "liveliness_token",
                "ingress",
                "pose-scores",
                false,
            ),
            ("affordance", "put", "ingress", "decisions", false),
        ] {
            assert_eq!(
                allowed(&c, who, msg, flow, &adv(topic)),
                want,
                "{who} {msg} {flow} {topic}/@adv/**"
            );
        }
        // The only wildcards are those of a topic's advanced key space (and the namespace's
        // liveliness tokens): none over the whole namespace, none over another topic.
        for r in c["rules"].as_array().unwrap() {
            for k in r["key_exprs"].as_array().unwrap() {
                let k = k.as_str().unwrap();
                if k == ns.zenoh_alive_all() {
                    continue;
                }
                if k.contains('*') {
                    let topic = k.strip_suffix("/@adv/**").unwrap_or_else(|| panic!("{k}"));
                    assert!(!topic.contains('*'), "{k}");
                }
            }
        }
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
