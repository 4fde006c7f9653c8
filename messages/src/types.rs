//! The message types. Sizes and offsets are pinned by the tests and written out in `LAYOUT.md`.

// zerocopy's derives emit an empty marker enum per field without `Debug`; when the struct comes
// from a local `macro_rules!` (`wire_struct!`) the lint sees them as this crate's own items.
// Every real type here derives `Debug`.
#![allow(missing_debug_implementations)]

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

use zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};

use crate::{DecodeError, MAGIC, SCHEMA_VERSION, Text, Wire};

/// Joints in a pose frame: 55 (SMPL-X body, hands and face) or fewer (22 for body-only data).
pub const MAX_JOINTS: usize = 55;
/// Objects in a scene.
pub const MAX_OBJECTS: usize = 64;
/// Model configurations one scoring stage may serve at once (Table 1 has 9, plus the gated one).
pub const MAX_CONFIGS: usize = 12;
/// Words with timings in one utterance.
pub const MAX_WORDS: usize = 128;
/// Angular-affordance features per object (arms max/mean, head max, body mean... see DESIGN.md).
pub const AFFORDANCE_FEATURES: usize = 6;

/// Object ids, categories, configuration and stage names: up to 28 bytes (32 on the wire).
pub type ShortText = Text<28>;
/// Recording and reference ids: up to 60 bytes (64 on the wire).
pub type IdText = Text<60>;
/// An object's id in its room (MM-Conv's are up to 25 bytes, the stand-in's up to 29).
pub type ObjectIdText = Text<60>;
/// Bundle ids (a sha256 in hex is 64 characters): up to 68 bytes (72 on the wire).
pub type BundleText = Text<68>;
/// The utterance: 2044 bytes of UTF-8 (2 KiB on the wire), all the text encoder keeps.
pub type UtteranceText = Text<2044>;
/// The referring expression of a cue (`that lamp`): up to 252 bytes (256 on the wire).
pub type PhraseText = Text<252>;
/// A free-form status line: up to 124 bytes (128 on the wire).
pub type StatusText = Text<124>;

/// One field of a wire type, for the layout tests and `LAYOUT.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldLayout {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
    pub ty: &'static str,
}

macro_rules! wire_struct {
    (
        $(#[doc = $doc:literal])*
        $name:ident $(, type_name = $tn:tt)? {
            $( $(#[doc = $fdoc:literal])* $f:ident : $t:ty ),* $(,)?
        }
    ) => {
        $(#[doc = $doc])*
        ///
        /// Wire data: `IntoBytes` rejects any padding at compile time, `FromBytes` any field
        /// with invalid bit patterns.
        #[derive(Clone, Copy, Debug, PartialEq, FromBytes, IntoBytes, KnownLayout, Immutable)]
        #[cfg_attr(feature = "iceoryx2", derive(ZeroCopySend))]
        $( #[cfg_attr(feature = "iceoryx2", type_name($tn))] )?
        #[repr(C)]
        pub struct $name {
            $( $(#[doc = $fdoc])* pub $f: $t ),*
        }

        impl $name {
            /// Every field with its offset and size, in order.
            pub const LAYOUT: &'static [FieldLayout] = &[
                $( FieldLayout {
                    name: stringify!($f),
                    offset: core::mem::offset_of!($name, $f),
                    size: core::mem::size_of::<$t>(),
                    ty: stringify!($t),
                } ),*
            ];
        }
    };
}

macro_rules! wire_impl {
    ($name:ident, $kind:expr, $tn:literal) => {
        impl Wire for $name {
            const KIND: u16 = $kind;
            const TYPE_NAME: &'static str = $tn;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn validate_body(&self) -> Result<(), DecodeError> {
                self.check()
            }
        }
    };
}

/// Message kinds, as in the header's `kind`.
pub mod kind {
    pub const POSE_FRAME: u16 = 1;
    pub const SCENE_GRAPH: u16 = 2;
    pub const REFERENCE_CUE: u16 = 3;
    pub const GROUND_TRUTH: u16 = 4;
    pub const POSE_SCORES: u16 = 5;
    pub const TEXT_SCORES: u16 = 6;
    pub const DECISION: u16 = 7;
    pub const END_OF_RECORDING: u16 = 8;
    pub const STAGE_HEALTH: u16 = 9;
    pub const STAGE_METRICS: u16 = 10;
    pub const CONTROL: u16 = 11;
    pub const CONTROL_REPLY: u16 = 12;
}

wire_struct! {
    /// The common header of every message (32 bytes).
    Header {
        /// [`MAGIC`], `"PREF"`.
        magic: u32,
        /// [`SCHEMA_VERSION`].
        schema_version: u16,
        /// One of [`kind`].
        kind: u16,
        /// Per publisher, counting from 0.
        sequence: u64,
        /// Event time in nanoseconds on the recording's clock (frame time, not wall time).
        event_time_ns: u64,
        /// Writer id: a stage number, or any value for a foreign writer.
        source: u32,
        /// Must be zero.
        reserved: u32,
    }
}

impl Header {
    /// A header for a message of type `M`.
    pub fn new<M: Wire>(sequence: u64, event_time_ns: u64, source: u32) -> Self {
        Self {
            magic: MAGIC,
            schema_version: SCHEMA_VERSION,
            kind: M::KIND,
            sequence,
            event_time_ns,
            source,
            reserved: 0,
        }
    }

    /// Magic, version, kind and the reserved word.
    pub fn validate<M: Wire>(&self) -> Result<(), DecodeError> {
        if self.magic != MAGIC {
            return Err(DecodeError::Magic(self.magic));
        }
        if self.schema_version != SCHEMA_VERSION {
            return Err(DecodeError::Version {
                got: self.schema_version,
                want: SCHEMA_VERSION,
            });
        }
        if self.kind != M::KIND {
            return Err(DecodeError::Kind {
                type_name: M::TYPE_NAME,
                got: self.kind,
                want: M::KIND,
            });
        }
        if self.reserved != 0 {
            return Err(DecodeError::Range {
                field: "header.reserved",
                value: i64::from(self.reserved),
            });
        }
        Ok(())
    }
}

fn count(field: &'static str, n: u32, cap: usize) -> Result<usize, DecodeError> {
    if n as usize > cap {
        return Err(DecodeError::Length {
            field,
            len: u64::from(n),
            cap: cap as u64,
        });
    }
    Ok(n as usize)
}

fn finite(field: &'static str, xs: impl IntoIterator<Item = f32>) -> Result<(), DecodeError> {
    for (index, x) in xs.into_iter().enumerate() {
        if !x.is_finite() {
            return Err(DecodeError::NonFinite { field, index });
        }
    }
    Ok(())
}

fn zero_f32(field: &'static str, xs: impl IntoIterator<Item = f32>) -> Result<(), DecodeError> {
    if xs.into_iter().any(|x| x.to_bits() != 0) {
        return Err(DecodeError::NonZeroPadding { field });
    }
    Ok(())
}

fn in_range(field: &'static str, x: f32, lo: f32, hi: f32) -> Result<(), DecodeError> {
    finite(field, [x])?;
    if !(lo..=hi).contains(&x) {
        return Err(DecodeError::Range {
            field,
            value: x as i64,
        });
    }
    Ok(())
}

fn zero_u32(field: &'static str, x: u32) -> Result<(), DecodeError> {
    if x != 0 {
        return Err(DecodeError::Range {
            field,
            value: i64::from(x),
        });
    }
    Ok(())
}

fn empty_texts<const N: usize>(field: &'static str, ts: &[Text<N>]) -> Result<(), DecodeError> {
    if ts
        .iter()
        .any(|t| t.len != [0; 4] || t.bytes.iter().any(|&b| b != 0))
    {
        return Err(DecodeError::NonZeroPadding { field });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------

wire_struct! {
    /// One body pose at one frame (776 bytes).
    PoseFrame, type_name = "poserefer/PoseFrame/v1" {
        header: Header,
        /// Frame number in the recording, from 0.
        frame_index: u64,
        /// Joints used in `joints`, 1..=55; the rest are zero.
        joint_count: u32,
        /// Frame rate in millihertz (30 fps = 30000), 1..=1,000,000.
        frame_rate_mhz: u32,
        recording_id: IdText,
        /// Joint positions in metres (x, y, z), world frame of the scene.
        joints: [[f32; 3]; MAX_JOINTS],
        /// Tracking confidence in [0, 1] (replay writes 1).
        confidence: f32,
    }
}
wire_impl!(PoseFrame, kind::POSE_FRAME, "poserefer/PoseFrame/v1");

impl PoseFrame {
    fn check(&self) -> Result<(), DecodeError> {
        let n = count("joint_count", self.joint_count, MAX_JOINTS)?;
        if n == 0 {
            return Err(DecodeError::Empty {
                field: "joint_count",
            });
        }
        if !(1..=1_000_000).contains(&self.frame_rate_mhz) {
            return Err(DecodeError::Range {
                field: "frame_rate_mhz",
                value: i64::from(self.frame_rate_mhz),
            });
        }
        self.recording_id.validate_nonempty("recording_id")?;
        finite("joints", self.joints[..n].iter().flatten().copied())?;
        zero_f32("joints", self.joints[n..].iter().flatten().copied())?;
        in_range("confidence", self.confidence, 0.0, 1.0)
    }
}

wire_struct! {
    /// One object of a scene (120 bytes).
    SceneObject {
        /// The object's id in the room, unique within the scene.
        id: ObjectIdText,
        /// Its category from the vocabulary (`coffee table`).
        category: ShortText,
        /// Centroid, metres.
        centre: [f32; 3],
        /// Extent of its bounding box, metres, each >= 0.
        size: [f32; 3],
    }
}

wire_struct! {
    /// The objects of a room as one recording sees them (7848 bytes). Latched: a late joiner
    /// gets the last one. Published before the recording's first frame.
    SceneGraph, type_name = "poserefer/SceneGraph/v2" {
        header: Header,
        /// The room (which fold model scores its references).
        scene_id: IdText,
        /// The recording this scene is the room of (cues name their recording, not the room).
        recording_id: IdText,
        /// Objects used, 0..=64; the rest are zero.
        object_count: u32,
        /// Must be zero.
        reserved: u32,
        objects: [SceneObject; MAX_OBJECTS],
    }
}
wire_impl!(SceneGraph, kind::SCENE_GRAPH, "poserefer/SceneGraph/v2");

impl SceneGraph {
    fn check(&self) -> Result<(), DecodeError> {
        self.scene_id.validate_nonempty("scene_id")?;
        self.recording_id.validate_nonempty("recording_id")?;
        zero_u32("reserved", self.reserved)?;
        let n = count("object_count", self.object_count, MAX_OBJECTS)?;
        for (i, o) in self.objects[..n].iter().enumerate() {
            o.id.validate_nonempty("objects.id")?;
            o.category.validate_nonempty("objects.category")?;
            finite("objects.centre", o.centre)?;
            finite("objects.size", o.size)?;
            if o.size.iter().any(|&s| s < 0.0) {
                return Err(DecodeError::Range {
                    field: "objects.size",
                    value: i as i64,
                });
            }
            if self.objects[..i].iter().any(|p| p.id == o.id) {
                return Err(DecodeError::Range {
                    field: "objects.id (duplicate)",
                    value: i as i64,
                });
            }
        }
        for o in &self.objects[n..] {
            empty_texts("objects", &[o.id])?;
            empty_texts("objects", &[o.category])?;
            zero_f32("objects", o.centre.into_iter().chain(o.size))?;
        }
        Ok(())
    }

    /// The objects in use.
    pub fn objects(&self) -> &[SceneObject] {
        &self.objects[..(self.object_count as usize).min(MAX_OBJECTS)]
    }
}

wire_struct! {
    /// When one word of the utterance was spoken (16 bytes).
    WordTiming {
        /// Byte range of the word in the utterance.
        start_byte: u32,
        end_byte: u32,
        /// Seconds from the start of the recording.
        start_s: f32,
        end_s: f32,
    }
}

wire_struct! {
    /// One reference to resolve (4544 bytes).
    ReferenceCue, type_name = "poserefer/ReferenceCue/v2" {
        header: Header,
        reference_id: IdText,
        recording_id: IdText,
        /// Frame of the gesture's hold, or -1 when there is none.
        hold_frame: i64,
        /// The referring phrase, seconds from the start of the recording (start <= end).
        phrase_start_s: f64,
        phrase_end_s: f64,
        /// Entries used in `words`, 0..=128.
        word_count: u32,
        /// Must be zero.
        reserved: u32,
        utterance: UtteranceText,
        /// The referring expression itself (`that lamp`), as annotated or as the words of the
        /// utterance spoken within the phrase window; may be empty (schema 3).
        phrase: PhraseText,
        words: [WordTiming; MAX_WORDS],
    }
}
wire_impl!(
    ReferenceCue,
    kind::REFERENCE_CUE,
    "poserefer/ReferenceCue/v2"
);

impl ReferenceCue {
    fn check(&self) -> Result<(), DecodeError> {
        self.reference_id.validate_nonempty("reference_id")?;
        self.recording_id.validate_nonempty("recording_id")?;
        if self.hold_frame < -1 {
            return Err(DecodeError::Range {
                field: "hold_frame",
                value: self.hold_frame,
            });
        }
        for (field, x) in [
            ("phrase_start_s", self.phrase_start_s),
            ("phrase_end_s", self.phrase_end_s),
        ] {
            if !x.is_finite() {
                return Err(DecodeError::NonFinite { field, index: 0 });
            }
        }
        if self.phrase_start_s > self.phrase_end_s {
            return Err(DecodeError::Range {
                field: "phrase_end_s",
                value: self.phrase_end_s as i64,
            });
        }
        zero_u32("reserved", self.reserved)?;
        // A reference without words is not one the text pathway can take (the method's
        // filter drops them offline): refused here, so no stage meets one.
        self.utterance.validate_nonempty("utterance")?;
        self.phrase.validate("phrase")?;
        let n = count("word_count", self.word_count, MAX_WORDS)?;
        let text = self.utterance.as_str();
        for (i, w) in self.words[..n].iter().enumerate() {
            let (a, b) = (w.start_byte as usize, w.end_byte as usize);
            if a > b || b > text.len() || !text.is_char_boundary(a) || !text.is_char_boundary(b) {
                return Err(DecodeError::Range {
                    field: "words.byte range",
                    value: i as i64,
                });
            }
            finite("words.start_s", [w.start_s, w.end_s])?;
            if w.start_s > w.end_s {
                return Err(DecodeError::Range {
                    field: "words.end_s",
                    value: i as i64,
                });
            }
        }
        if self.words[n..].iter().any(|w| {
            w.start_byte != 0
                || w.end_byte != 0
                || w.start_s.to_bits() != 0
                || w.end_s.to_bits() != 0
        }) {
            return Err(DecodeError::NonZeroPadding { field: "words" });
        }
        Ok(())
    }

    /// The hold frame, if any.
    pub fn hold(&self) -> Option<u64> {
        u64::try_from(self.hold_frame).ok()
    }
}

wire_struct! {
    /// The annotated target of a reference, for scoring only (224 bytes).
    GroundTruth, type_name = "poserefer/GroundTruth/v2" {
        header: Header,
        reference_id: IdText,
        recording_id: IdText,
        target_object_id: ObjectIdText,
    }
}
wire_impl!(GroundTruth, kind::GROUND_TRUTH, "poserefer/GroundTruth/v2");

impl GroundTruth {
    fn check(&self) -> Result<(), DecodeError> {
        self.reference_id.validate_nonempty("reference_id")?;
        self.recording_id.validate_nonempty("recording_id")?;
        self.target_object_id.validate_nonempty("target_object_id")
    }
}

fn check_configs(configs: &[ShortText; MAX_CONFIGS], n: usize) -> Result<(), DecodeError> {
    for (i, c) in configs[..n].iter().enumerate() {
        c.validate_nonempty("configs")?;
        if configs[..i].contains(c) {
            return Err(DecodeError::Range {
                field: "configs (duplicate)",
                value: i as i64,
            });
        }
    }
    empty_texts("configs", &configs[n..])
}

fn check_scores(
    scores: &[[f32; MAX_OBJECTS]; MAX_CONFIGS],
    configs: usize,
    objects: usize,
) -> Result<(), DecodeError> {
    for (c, row) in scores.iter().enumerate() {
        if c < configs {
            finite("scores", row[..objects].iter().copied())?;
            zero_f32("scores", row[objects..].iter().copied())?;
        } else {
            zero_f32("scores", row.iter().copied())?;
        }
    }
    Ok(())
}

wire_struct! {
    /// The pose pathway's output for one reference (5168 bytes): affordance features and a
    /// score per object for every configuration the stage serves.
    PoseScores, type_name = "poserefer/PoseScores/v1" {
        header: Header,
        reference_id: IdText,
        /// The model bundle the scores come from; fusion refuses to mix bundles.
        bundle_id: BundleText,
        /// Objects scored, in the scene's order, 0..=64.
        object_count: u32,
        /// Configurations in `configs` and rows of `scores`, 0..=12.
        config_count: u32,
        /// Configuration names (`P`, `PT`, ...), unique.
        configs: [ShortText; MAX_CONFIGS],
        /// The 6 angular-affordance features per object.
        features: [[f32; AFFORDANCE_FEATURES]; MAX_OBJECTS],
        /// `scores[c][o]`: pose-pathway score of object `o` under configuration `c`.
        scores: [[f32; MAX_OBJECTS]; MAX_CONFIGS],
    }
}
wire_impl!(PoseScores, kind::POSE_SCORES, "poserefer/PoseScores/v1");

impl PoseScores {
    fn check(&self) -> Result<(), DecodeError> {
        self.reference_id.validate_nonempty("reference_id")?;
        self.bundle_id.validate_nonempty("bundle_id")?;
        let n = count("object_count", self.object_count, MAX_OBJECTS)?;
        let c = count("config_count", self.config_count, MAX_CONFIGS)?;
        check_configs(&self.configs, c)?;
        finite("features", self.features[..n].iter().flatten().copied())?;
        zero_f32("features", self.features[n..].iter().flatten().copied())?;
        check_scores(&self.scores, c, n)
    }
}

wire_struct! {
    /// The text pathway's output for one reference (3632 bytes).
    TextScores, type_name = "poserefer/TextScores/v1" {
        header: Header,
        reference_id: IdText,
        bundle_id: BundleText,
        object_count: u32,
        config_count: u32,
        configs: [ShortText; MAX_CONFIGS],
        /// `scores[c][o]`: text-pathway score of object `o` under configuration `c`.
        scores: [[f32; MAX_OBJECTS]; MAX_CONFIGS],
    }
}
wire_impl!(TextScores, kind::TEXT_SCORES, "poserefer/TextScores/v1");

impl TextScores {
    fn check(&self) -> Result<(), DecodeError> {
        self.reference_id.validate_nonempty("reference_id")?;
        self.bundle_id.validate_nonempty("bundle_id")?;
        let n = count("object_count", self.object_count, MAX_OBJECTS)?;
        let c = count("config_count", self.config_count, MAX_CONFIGS)?;
        check_configs(&self.configs, c)?;
        check_scores(&self.scores, c, n)
    }
}

/// What a decision was decided from: `Decision::mode` on the wire, a validated `u32` (an enum
/// in a wire type would let a foreign writer make a read undefined behaviour).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    /// Both pathways fused.
    Fused,
    /// The text pathway was absent.
    PoseOnly,
    /// The pose pathway was absent.
    TextOnly,
    /// Nothing could score the reference; no ranking, `reason` says why.
    None,
}

impl Mode {
    /// Every mode, in the order of their wire values.
    pub const ALL: [Mode; 4] = [Mode::Fused, Mode::PoseOnly, Mode::TextOnly, Mode::None];

    /// The value on the wire.
    pub const fn as_u32(self) -> u32 {
        match self {
            Mode::Fused => 0,
            Mode::PoseOnly => 1,
            Mode::TextOnly => 2,
            Mode::None => 3,
        }
    }

    /// The name the scorer's files and the logs use (`fused`, `pose_only`, `text_only`,
    /// `none`).
    pub const fn name(self) -> &'static str {
        match self {
            Mode::Fused => "fused",
            Mode::PoseOnly => "pose_only",
            Mode::TextOnly => "text_only",
            Mode::None => "none",
        }
    }

    /// Whether the decision ranks objects (every mode but [`Mode::None`]).
    pub const fn is_ranked(self) -> bool {
        !matches!(self, Mode::None)
    }
}

impl TryFrom<u32> for Mode {
    type Error = DecodeError;

    /// The mode of a wire value; anything else is the decoder's `Range` error on `mode`.
    fn try_from(v: u32) -> Result<Self, DecodeError> {
        Mode::ALL
            .into_iter()
            .find(|m| m.as_u32() == v)
            .ok_or(DecodeError::Range {
                field: "mode",
                value: i64::from(v),
            })
    }
}

impl From<Mode> for u32 {
    fn from(m: Mode) -> u32 {
        m.as_u32()
    }
}

impl core::fmt::Display for Mode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// `Decision::mode`'s wire value of [`Mode::Fused`].
pub const MODE_FUSED: u32 = Mode::Fused.as_u32();
/// `Decision::mode`'s wire value of [`Mode::PoseOnly`].
pub const MODE_POSE_ONLY: u32 = Mode::PoseOnly.as_u32();
/// `Decision::mode`'s wire value of [`Mode::TextOnly`].
pub const MODE_TEXT_ONLY: u32 = Mode::TextOnly.as_u32();
/// `Decision::mode`'s wire value of [`Mode::None`].
pub const MODE_NONE: u32 = Mode::None.as_u32();

/// A decision's mode (a wire value) by its [`Mode::name`]; a value no mode has (which the
/// decoder refuses) reads `none`.
pub fn mode_name(mode: u32) -> &'static str {
    Mode::try_from(mode).map_or(Mode::None.name(), Mode::name)
}

/// `Decision::reason`: why a reference has no ranking ([`Mode::None`]).
pub mod reason {
    /// A ranked decision.
    pub const NONE: u32 = 0;
    /// Neither pathway scored it.
    pub const NO_PATHWAY: u32 = 1;
    /// Its recording's scene graph never came.
    pub const NO_SCENE: u32 = 2;
    /// The configuration's pathways did not score it.
    pub const NOT_SCORED_FOR_CONFIG: u32 = 3;
    /// The highest code.
    pub const MAX: u32 = 3;

    /// What a code says, in words.
    pub fn text(code: u32) -> &'static str {
        match code {
            NONE => "",
            NO_PATHWAY => "neither pathway scored it",
            NO_SCENE => "its recording's scene graph never came",
            NOT_SCORED_FOR_CONFIG => "the configuration's pathways did not score it",
            _ => "unknown",
        }
    }

    /// The code of a reason given in words (as [`text`] gives them); unknown words: 0.
    pub fn code(words: &str) -> u32 {
        (1..=MAX).find(|&c| text(c) == words).unwrap_or(NONE)
    }
}

wire_struct! {
    /// Fusion's answer for one reference (4888 bytes): objects ranked best first.
    Decision, type_name = "poserefer/Decision/v2" {
        header: Header,
        reference_id: IdText,
        recording_id: IdText,
        bundle_id: BundleText,
        /// The configuration that decided.
        config: ShortText,
        /// A [`Mode`]'s wire value ([`Mode::as_u32`]); [`Decision::mode`] reads it.
        mode: u32,
        /// Entries used in the ranked arrays, 0..=64.
        ranked_count: u32,
        /// Softmax probability of the top object, in [0, 1].
        confidence: f32,
        /// With [`Mode::None`], why ([`reason`]); 0 otherwise. (Was a reserved zero word: a
        /// ranked decision's bytes are unchanged.)
        reason: u32,
        /// Indices into the scene's objects, best first, unique.
        ranked_indices: [u32; MAX_OBJECTS],
        ranked_ids: [ObjectIdText; MAX_OBJECTS],
        /// Fused scores, in ranked order.
        ranked_scores: [f32; MAX_OBJECTS],
    }
}
wire_impl!(Decision, kind::DECISION, "poserefer/Decision/v2");

impl Decision {
    /// The decision's [`Mode`] (the `mode` field is its wire value); `Range` on `mode` for a
    /// value no mode has, which a decoded decision never holds.
    pub fn mode(&self) -> Result<Mode, DecodeError> {
        Mode::try_from(self.mode)
    }

    fn check(&self) -> Result<(), DecodeError> {
        self.reference_id.validate_nonempty("reference_id")?;
        self.recording_id.validate_nonempty("recording_id")?;
        self.bundle_id.validate("bundle_id")?;
        self.config.validate("config")?;
        let mode = Mode::try_from(self.mode)?;
        let n = count("ranked_count", self.ranked_count, MAX_OBJECTS)?;
        in_range("confidence", self.confidence, 0.0, 1.0)?;
        // A ranked decision has no reason; an unranked one has one and ranks nothing.
        let unranked = !mode.is_ranked();
        if self.reason > reason::MAX || unranked != (self.reason != reason::NONE) {
            return Err(DecodeError::Range {
                field: "reason",
                value: i64::from(self.reason),
            });
        }
        if unranked && n != 0 {
            return Err(DecodeError::Range {
                field: "ranked_count",
                value: n as i64,
            });
        }
        let mut seen = [false; MAX_OBJECTS];
        for &i in &self.ranked_indices[..n] {
            let i = i as usize;
            if i >= MAX_OBJECTS || seen[i] {
                return Err(DecodeError::Range {
                    field: "ranked_indices",
                    value: i as i64,
                });
            }
            seen[i] = true;
        }
        if self.ranked_indices[n..].iter().any(|&i| i != 0) {
            return Err(DecodeError::NonZeroPadding {
                field: "ranked_indices",
            });
        }
        for t in &self.ranked_ids[..n] {
            t.validate("ranked_ids")?;
        }
        empty_texts("ranked_ids", &self.ranked_ids[n..])?;
        finite("ranked_scores", self.ranked_scores[..n].iter().copied())?;
        zero_f32("ranked_scores", self.ranked_scores[n..].iter().copied())
    }
}

wire_struct! {
    /// The end of a recording: no frame or cue of it follows (112 bytes). The header's event
    /// time is the watermark: everything up to it has been sent. The mark travels on a topic
    /// of its own, so it can overtake the last items: a reader knows it has them all once it
    /// has received an item whose header sequence is at least `next_sequence - 1`.
    EndOfRecording, type_name = "poserefer/EndOfRecording/v2" {
        header: Header,
        recording_id: IdText,
        /// Items (frames, cues, scores, decisions) sent for the recording.
        frame_count: u64,
        /// The data topic's next header sequence when the mark was sent: every item of the
        /// recording has a smaller one (0: nothing was ever sent on it).
        next_sequence: u64,
    }
}
wire_impl!(
    EndOfRecording,
    kind::END_OF_RECORDING,
    "poserefer/EndOfRecording/v2"
);

impl EndOfRecording {
    fn check(&self) -> Result<(), DecodeError> {
        self.recording_id.validate_nonempty("recording_id")
    }
}

/// `StageHealth::state` values.
pub mod health {
    pub const STARTING: u32 = 0;
    pub const RUNNING: u32 = 1;
    pub const DEGRADED: u32 = 2;
    pub const STOPPING: u32 = 3;
}

wire_struct! {
    /// A stage's state, published on change and as a heartbeat every 50 ms (208 bytes). Its
    /// header's event time is the sender's wall clock (nanoseconds since the Unix epoch) when it
    /// was sent, or 0 from a writer that does not stamp it: a launcher compares the clocks of
    /// the hosts by it.
    StageHealth, type_name = "poserefer/StageHealth/v1" {
        header: Header,
        stage: ShortText,
        /// One of [`health`].
        state: u32,
        /// The stage's process id.
        pid: u32,
        /// Nanoseconds since the stage started (wall clock: health is about the process).
        uptime_ns: u64,
        /// What is wrong, when degraded.
        status: StatusText,
    }
}
wire_impl!(StageHealth, kind::STAGE_HEALTH, "poserefer/StageHealth/v1");

impl StageHealth {
    fn check(&self) -> Result<(), DecodeError> {
        self.stage.validate_nonempty("stage")?;
        if self.state > health::STOPPING {
            return Err(DecodeError::Range {
                field: "state",
                value: i64::from(self.state),
            });
        }
        self.status.validate("status")
    }
}

wire_struct! {
    /// A stage's counters and latency since it started (112 bytes).
    StageMetrics, type_name = "poserefer/StageMetrics/v1" {
        header: Header,
        stage: ShortText,
        messages_in: u64,
        messages_out: u64,
        decode_errors: u64,
        dropped: u64,
        /// Processing time per message, microseconds.
        latency_p50_us: f32,
        latency_p99_us: f32,
        /// Fraction of wall time spent working, [0, 1].
        busy_fraction: f32,
        /// Must be zero.
        reserved: u32,
    }
}
wire_impl!(
    StageMetrics,
    kind::STAGE_METRICS,
    "poserefer/StageMetrics/v1"
);

impl StageMetrics {
    fn check(&self) -> Result<(), DecodeError> {
        self.stage.validate_nonempty("stage")?;
        finite("latency", [self.latency_p50_us, self.latency_p99_us])?;
        if self.latency_p50_us < 0.0 || self.latency_p99_us < 0.0 {
            return Err(DecodeError::Range {
                field: "latency",
                value: -1,
            });
        }
        in_range("busy_fraction", self.busy_fraction, 0.0, 1.0)?;
        zero_u32("reserved", self.reserved)
    }
}

/// `Control::command` values.
pub mod command {
    /// Stop the stage (if running) and start it again with its settings.
    pub const RESTART: u32 = 0;
    /// Stop the stage and keep it stopped (no respawn).
    pub const STOP: u32 = 1;
    /// Start a stopped stage, with `args` (`key=value` lines) over its settings.
    pub const START: u32 = 2;
    /// Reply with the stage's settings and their current values.
    pub const SETTINGS: u32 = 3;
    /// Reply with every stage's state.
    pub const STATUS: u32 = 4;
}

/// `ControlReply::status` values.
pub mod reply {
    pub const OK: u32 = 0;
    pub const ERROR: u32 = 1;
}

/// `key=value` lines of a control command (1 KiB).
pub type ArgsText = Text<1020>;

wire_struct! {
    /// A command to a pipeline's launcher (`poserefer ctl`), 1104 bytes.
    Control, type_name = "poserefer/Control/v1" {
        header: Header,
        /// Chosen by the sender; the reply carries it back.
        request_id: u64,
        /// One of [`command`].
        command: u32,
        /// Must be zero.
        reserved: u32,
        /// The stage the command is about (empty for `STATUS`).
        stage: ShortText,
        /// `key=value` lines, one per setting (`START` only).
        args: ArgsText,
    }
}
wire_impl!(Control, kind::CONTROL, "poserefer/Control/v1");

impl Control {
    fn check(&self) -> Result<(), DecodeError> {
        if self.command > command::STATUS {
            return Err(DecodeError::Range {
                field: "command",
                value: i64::from(self.command),
            });
        }
        zero_u32("reserved", self.reserved)?;
        self.stage.validate("stage")?;
        if self.command != command::STATUS && self.stage.as_str().is_empty() {
            return Err(DecodeError::Empty { field: "stage" });
        }
        self.args.validate("args")
    }
}

wire_struct! {
    /// The launcher's answer to a [`Control`] (2064 bytes).
    ControlReply, type_name = "poserefer/ControlReply/v1" {
        header: Header,
        request_id: u64,
        /// One of [`reply`].
        status: u32,
        /// Must be zero.
        reserved: u32,
        /// What was done, the settings asked for, or what was wrong.
        text: StatusLongText,
    }
}
wire_impl!(
    ControlReply,
    kind::CONTROL_REPLY,
    "poserefer/ControlReply/v1"
);

/// The text of a control reply (2 KiB).
pub type StatusLongText = Text<2012>;

impl ControlReply {
    fn check(&self) -> Result<(), DecodeError> {
        if self.status > reply::ERROR {
            return Err(DecodeError::Range {
                field: "status",
                value: i64::from(self.status),
            });
        }
        zero_u32("reserved", self.reserved)?;
        self.text.validate("text")
    }
}

/// Calls `$m!(Type)` for every message type (tests, fuzz targets and docs iterate with it).
#[macro_export]
macro_rules! for_each_message {
    ($m:ident) => {
        $m!(PoseFrame);
        $m!(SceneGraph);
        $m!(ReferenceCue);
        $m!(GroundTruth);
        $m!(PoseScores);
        $m!(TextScores);
        $m!(Decision);
        $m!(EndOfRecording);
        $m!(StageHealth);
        $m!(StageMetrics);
        $m!(Control);
        $m!(ControlReply);
    };
}
