//! Feeds arbitrary bytes to the `ControlReply` decoders: none may panic, and what decodes re-encodes
//! to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use poserefer_messages::{ControlReply, decode, decode_box, encode, view};

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = decode::<ControlReply>(data) {
        assert_eq!(encode(&m), data);
    }
    let _ = decode_box::<ControlReply>(data);
    let _ = view::<ControlReply>(data);
});
