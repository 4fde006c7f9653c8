//! The pipeline as a client outside this runtime must see it, written out from the Rust
//! constants: the Python package (`python/poserefer/pipeline.toml`) reads this, so its topic
//! names, types, graph, name patterns and iceoryx2 settings are not a second hand-kept list.
//!
//! [`spec_toml`] is the file's text. `stages/runtime/tests/pipeline_spec.rs` compares it with
//! the file in the package and fails when they differ (`POSEREFER_BLESS=1` rewrites the file),
//! as `messages/tests/wire.rs` does for `LAYOUT.md`'s tables.
//!
//! What it holds:
//!
//! - `schema_version`, `magic`: the wire's;
//! - `[names]`: every name pattern of [`crate::names`], with `{ns}`, `{topic}` and `{stage}`
//!   for the parts, and the rule names follow;
//! - `[stages]`: the stage names ([`crate::stage::name`]), the heartbeat period and the
//!   health states;
//! - `[iceoryx2]`: what a foreign port must match to join a topic's services as
//!   [`crate::iox::IoxBus`] makes them ([`IoxOptions::default`], the event ids, the attach
//!   slots and their hash, with examples to check an implementation against);
//! - `[zenoh]`: what [`crate::zen::ZenohBus`] does that a peer should do alike;
//! - `[[topic]]`: every topic ([`topics::ALL`]): name, type name, kind, size, latched, lossy,
//!   history, its writers and readers ([`GRAPH`]), and for an end-mark topic the data topic
//!   its marks count ([`topics::MARKS`]);
//! - `[[message]]`: every wire type's layout (as in `messages/LAYOUT.md`).

use std::fmt::Write as _;

use poserefer_messages::{self as msg, FieldLayout, Wire};

use crate::iox::{
    ATTACH_SLOT_MULTIPLIER, ATTACH_SLOT_SHIFT, ATTACH_SLOTS, EVENT_DATA, EVENT_HELLO,
    EVENT_LATCH_REQUEST, EVENT_LATCH_STOP, IoxOptions, attach_slot,
};
use crate::names::{Namespace, ROOT, topics};
use crate::stage::{GRAPH, Metrics, name};

/// Where the package keeps the file, from the repository's root.
pub const SPEC_PATH: &str = "python/poserefer/pipeline.toml";

/// A TOML basic string (JSON's escapes are TOML's).
fn q(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into())
}

fn list(xs: &[&str]) -> String {
    let items: Vec<String> = xs.iter().map(|x| q(x)).collect();
    format!("[{}]", items.join(", "))
}

/// The name patterns, made by the functions of [`Namespace`] (with a placeholder namespace,
/// topic and stage, replaced by `{ns}`, `{topic}` and `{stage}`), so they cannot drift from
/// what the runtime names.
fn patterns() -> Vec<(&'static str, String)> {
    const NS: &str = "ns-placeholder";
    let Ok(ns) = Namespace::new(NS) else {
        return Vec::new();
    };
    let (t, s) = ("topic-placeholder", "stage-placeholder");
    let fix = |x: String| {
        x.replace(NS, "{ns}")
            .replace(t, "{topic}")
            .replace(s, "{stage}")
    };
    vec![
        ("service", fix(ns.iox_service(t))),
        ("wake", fix(ns.iox_wake(t))),
        ("attached", fix(ns.iox_attached(t))),
        ("latch", fix(ns.iox_latch(t))),
        ("node", fix(ns.iox_node(s))),
        ("node_prefix", fix(ns.iox_node_prefix())),
        ("zenoh_key", fix(ns.zenoh_key(t))),
        ("alive", fix(ns.zenoh_alive(s))),
        ("alive_all", fix(ns.zenoh_alive_all())),
        ("alive_prefix", fix(ns.zenoh_alive_prefix())),
    ]
}

fn fields(out: &mut String, layout: &[FieldLayout]) {
    out.push_str("fields = [\n");
    for f in layout {
        let _ = writeln!(
            out,
            "  [{}, {}, {}, {}],",
            q(f.name),
            f.offset,
            f.size,
            q(&f.ty.replace(' ', ""))
        );
    }
    out.push_str("]\n");
}

/// The text of `python/poserefer/pipeline.toml`.
pub fn spec_toml() -> String {
    let mut o = String::new();
    o.push_str(
        "# The PoseRefer pipeline as a client outside the Rust runtime sees it: topics and their\n\
         # types, who writes and who reads each, the names of services and keys, and the\n\
         # iceoryx2 settings a port must match. Generated from the Rust constants\n\
         # (stages/runtime/src/foreign.rs); `POSEREFER_BLESS=1 cargo test --release -p\n\
         # poserefer-runtime --test pipeline_spec` rewrites it, and that test fails when it\n\
         # drifts. Do not edit.\n\n",
    );
    let _ = writeln!(o, "schema_version = {}", msg::SCHEMA_VERSION);
    let _ = writeln!(o, "magic = {}", msg::MAGIC);

    o.push_str(
        "\n# {ns} is the pipeline's namespace, {topic} and {stage} names from [[topic]] and\n\
         # [stages]; every name follows `rule`.\n[names]\n",
    );
    let _ = writeln!(o, "root = {}", q(ROOT));
    for (k, v) in patterns() {
        let _ = writeln!(o, "{k} = {}", q(&v));
    }
    o.push_str("name_max_len = 32\nname_chars = \"abcdefghijklmnopqrstuvwxyz0123456789-_\"\n");

    o.push_str("\n[stages]\n");
    let _ = writeln!(o, "core = {}", list(&name::CORE));
    let _ = writeln!(o, "all = {}", list(&name::ALL));
    let _ = writeln!(
        o,
        "# The topic every stage says it is alive on.\nhealth_topic = {}",
        q(topics::HEALTH.name())
    );
    let _ = writeln!(
        o,
        "# A stage says it is alive on `health` this often (fusion counts one silent for\n\
         # 200 ms as absent in real time).\nheartbeat_ms = {}",
        Metrics::HEARTBEAT.as_millis()
    );
    let _ = writeln!(
        o,
        "health_states = {{ starting = {}, running = {}, degraded = {}, stopping = {} }}",
        msg::health::STARTING,
        msg::health::RUNNING,
        msg::health::DEGRADED,
        msg::health::STOPPING
    );

    let io = IoxOptions::default();
    o.push_str(
        "\n# A topic is a publish-subscribe service of the message type (type name, size and\n\
         # alignment 8 checked by iceoryx2) with max_publishers, max_subscribers, subscriber\n\
         # buffer max(subscriber_buffer, history), history size and safe overflow on lossy and\n\
         # latched topics; plus event services `wake` (event ids data, hello), `latch`\n\
         # (latch_request, latch_stop) for topics with history, and `attached` (event ids\n\
         # 0..attach_slots) for reliable topics. The Rust ports are `ipc_threadsafe`, the same\n\
         # shared-memory layout as `ipc`.\n[iceoryx2]\n",
    );
    let _ = writeln!(o, "max_publishers = {}", io.max_publishers);
    let _ = writeln!(o, "max_subscribers = {}", io.max_subscribers);
    let _ = writeln!(o, "subscriber_buffer = {}", io.buffer);
    let _ = writeln!(
        o,
        "# How long a new publisher of a reliable topic waits for its subscribers' answers.\n\
         settle_ms = {}",
        io.settle.as_millis()
    );
    let _ = writeln!(o, "event_data = {}", EVENT_DATA.as_value());
    let _ = writeln!(
        o,
        "event_latch_request = {}",
        EVENT_LATCH_REQUEST.as_value()
    );
    let _ = writeln!(o, "event_latch_stop = {}", EVENT_LATCH_STOP.as_value());
    let _ = writeln!(o, "event_hello = {}", EVENT_HELLO.as_value());
    let _ = writeln!(o, "attach_slots = {ATTACH_SLOTS}");
    o.push_str(
        "# attach_slot(id) = ((lo ^ hi) * multiplier mod 2^64) >> shift, mod attach_slots, where\n\
         # lo and hi are the 64-bit halves of the subscriber's port id.\n",
    );
    let _ = writeln!(
        o,
        "attach_slot_multiplier = {}",
        q(&format!("{ATTACH_SLOT_MULTIPLIER:#x}"))
    );
    let _ = writeln!(o, "attach_slot_shift = {ATTACH_SLOT_SHIFT}");
    o.push_str(
        "# [port id (decimal, as a string: it is 128 bits), its slot]\nattach_slot_examples = [\n",
    );
    let ids: [u128; 6] = [
        0,
        1,
        0xFFFF_FFFF_FFFF_FFFF,
        1 << 64,
        158_456_594_424_834_485_474_857_845_209,
        u128::MAX,
    ];
    for id in ids {
        let _ = writeln!(o, "  [{}, {}],", q(&id.to_string()), attach_slot(id));
    }
    o.push_str("]\n");

    o.push_str(
        "\n# A Zenoh peer as the stages are one: multicast scouting off, explicit endpoints,\n\
         # publishers with congestion control `block` and express; a latched topic's publisher\n\
         # answers queries on its key with its last message, and a new subscriber queries once.\n\
         [zenoh]\n",
    );
    o.push_str("congestion_control = \"block\"\nexpress = true\n");
    let _ = writeln!(
        o,
        "latched_query_timeout_ms = 2000\nlowlatency = {}\nlowlatency_max_message = {}",
        crate::zen::ZenohOptions::default().lowlatency,
        crate::zen::LOWLATENCY_MAX_MESSAGE
    );

    for t in topics::ALL {
        let (writers, readers) = GRAPH
            .iter()
            .find(|(n, _, _)| *n == t.name)
            .map_or((&[][..], &[][..]), |(_, w, r)| (*w, *r));
        o.push_str("\n[[topic]]\n");
        let _ = writeln!(o, "name = {}", q(t.name));
        let _ = writeln!(o, "type_name = {}", q(t.type_name));
        let _ = writeln!(o, "kind = {}", t.kind);
        let _ = writeln!(o, "size = {}", t.size);
        let _ = writeln!(o, "latched = {}", t.latched);
        let _ = writeln!(o, "lossy = {}", t.lossy);
        let _ = writeln!(o, "history = {}", t.history);
        let _ = writeln!(o, "writers = {}", list(writers));
        let _ = writeln!(o, "readers = {}", list(readers));
        if let Some(data) = topics::closes(t.name) {
            let _ = writeln!(o, "# Its end marks count the messages of this topic.");
            let _ = writeln!(o, "closes = {}", q(data));
        }
    }

    let mut part = |name: &str, kind: u16, type_name: &str, size: usize, layout| {
        o.push_str("\n[[message]]\n");
        let _ = writeln!(o, "name = {}", q(name));
        let _ = writeln!(o, "kind = {kind}");
        let _ = writeln!(o, "type_name = {}", q(type_name));
        let _ = writeln!(o, "size = {size}");
        fields(&mut o, layout);
    };
    part(
        "Header",
        0,
        "",
        size_of::<msg::Header>(),
        msg::Header::LAYOUT,
    );
    part(
        "SceneObject",
        0,
        "",
        size_of::<msg::SceneObject>(),
        msg::SceneObject::LAYOUT,
    );
    part(
        "WordTiming",
        0,
        "",
        size_of::<msg::WordTiming>(),
        msg::WordTiming::LAYOUT,
    );
    macro_rules! m {
        ($t:ident) => {
            part(
                stringify!($t),
                <msg::$t as Wire>::KIND,
                <msg::$t as Wire>::TYPE_NAME,
                size_of::<msg::$t>(),
                msg::$t::LAYOUT,
            );
        };
    }
    poserefer_messages::for_each_message!(m);
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_is_toml_that_says_what_the_runtime_does() {
        let spec: toml::Table = toml::from_str(&spec_toml()).unwrap_or_else(|e| panic!("{e}"));
        let names = spec["names"].as_table().unwrap_or_else(|| panic!("names"));
        assert_eq!(names["service"].as_str(), Some("poserefer/{ns}/{topic}"));
        assert_eq!(
            names["alive"].as_str(),
            Some("poserefer/{ns}/alive/{stage}")
        );
        let topics = spec["topic"].as_array().unwrap_or_else(|| panic!("topics"));
        assert_eq!(topics.len(), topics::ALL.len());
        let messages = spec["message"].as_array().unwrap_or_else(|| panic!("m"));
        assert_eq!(messages.len(), 3 + 12);
        let iox = spec["iceoryx2"].as_table().unwrap_or_else(|| panic!("iox"));
        assert_eq!(iox["attach_slots"].as_integer(), Some(4096));
    }
}
