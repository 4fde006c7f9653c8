//! Feeds arbitrary bytes to the `GroundTruth` decoders: none may panic, and what decodes re-encodes
//! to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use poserefer_messages::{GroundTruth, decode, decode_box, encode, view};

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = decode::<GroundTruth>(data) {
        assert_eq!(encode(&m), data);
    }
    let _ = decode_box::<GroundTruth>(data);
    let _ = view::<GroundTruth>(data);
});
