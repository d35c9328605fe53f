//! The wire types of the runtime's iceoryx2 services: everything a vehicle-side client in
//! any language must lay out identically. All are `#[repr(C)]`, fixed-size, little-endian
//! native types with explicit padding fields, and carry an iceoryx2 type name that both
//! sides must declare (iceoryx2 refuses to connect ports whose type names, sizes or
//! alignments differ).
//!
//! Services, under a configurable prefix `P` (default `lidarseg`):
//!
//! | service            | pattern          | payload          | user header      | type names |
//! |--------------------|------------------|------------------|------------------|------------|
//! | `P/scans`          | publish-subscribe| `[Point]` slice  | [`ScanHeader`]   | `lidarseg::Point`, `lidarseg::ScanHeader` |
//! | `P/scans/event`    | event            | —                | —                | — |
//! | `P/labels`         | publish-subscribe| `[u8]` slice     | [`LabelsHeader`] | `u8`, `lidarseg::LabelsHeader` |
//! | `P/labels/event`   | event            | —                | —                | — |
//! | `P/classes`        | publish-subscribe| [`ClassesMessage`] | none           | `lidarseg::ClassesMessage` |
//! | `P/control`        | request-response | [`ControlRequest`] | [`ControlResponse`] | `lidarseg::ControlRequest`, `lidarseg::ControlResponse` |
//! | `P/control/event`  | event            | —                | —                | — |
//! | `P/health`         | publish-subscribe| [`HealthMessage`] | none            | `lidarseg::HealthMessage` |
//!
//! A client that sends scans: open `P/scans` with `subscriber_max_buffer_size(1)`,
//! `enable_safe_overflow(true)` and `max_publishers(1)`, loan a slice of `point_count`
//! points, write them in place, fill the header, send, then `notify()` on `P/scans/event`.
//! A client that reads labels: subscribe to `P/labels` and wait on `P/labels/event`; each
//! labels message has exactly `point_count` labels, one train id per point of the scan with
//! the same `sequence`, in the scan's point order.
//!
//! Every scan the runtime takes ends as exactly one labels message or as a counted drop:
//! - a good scan: one label per point;
//! - `point_count` disagreeing with the payload's length: [`errors::COUNT_MISMATCH`], one
//!   ignore label per payload point;
//! - a payload over the sensor's `max_points` (whatever its header says):
//!   [`errors::TOO_MANY_POINTS`] and no labels (`point_count` 0);
//! - no valid point, or a failed inference: the error, one ignore label per point;
//! - a scan overwritten before it was taken: counted in the next message's `dropped_before`;
//! - a `sequence` not above the previous one of the same publisher: labelled as usual and
//!   flagged [`flags::OUT_OF_ORDER`], with no drops counted; a new publisher (e.g. a
//!   restarted sender) starts the accounting again.
//!
//! `P/classes` keeps the last class table (history 1) so a late joiner can name the train
//! ids, and `P/health` the last health assessment (ok / warn / error, every 500 ms). On
//! `P/control` a client sends one [`ControlRequest`] and `notify()`s `P/control/event`; the
//! runtime answers each request exactly once with a [`ControlResponse`] (`load` and
//! `rollback` when the new model serves or with the reason it does not, `status` at once),
//! within one scan's processing plus the request's own work however many scans wait.
//!
//! The runtime refuses to serve on a `P/scans` (or `P/labels`, `P/classes`, `P/health`) that
//! another program created with other settings (more publishers, a larger buffer, no safe
//! overflow), naming the setting.
//!
//! C layout of the headers (sizes are checked by the tests below):
//! ```c
//! struct Point        { float x, y, z, remission; };                        /* 16 bytes */
//! struct ScanHeader   { uint64_t sequence, timestamp_ns;
//!                       uint32_t point_count, sensor_id; };                 /* 24 bytes */
//! struct LabelsHeader { uint64_t sequence, timestamp_ns, age_ns;
//!                       uint32_t bundle_version, point_count, flags, dropped_before;
//!                       uint32_t stage_ns[7]; uint32_t error;
//!                       uint8_t bundle_id[32]; };                           /* 104 bytes */
//! ```

use std::time::Duration;

use iceoryx2::prelude::ZeroCopySend;

use crate::classes::table::{ChannelRole, ClassTable};
use crate::stats::Histogram;

/// Header of one scan on `P/scans`; the payload is `point_count` [`Point`](crate::Point)s.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ScanHeader")]
pub struct ScanHeader {
    /// The sender's scan counter, increasing by one per scan; gaps are counted as drops, a
    /// repeated or backwards value is flagged [`flags::OUT_OF_ORDER`].
    pub sequence: u64,
    /// Acquisition time, nanoseconds since the Unix epoch (the sender's clock); 0 for a scan
    /// without a time, which is then never late and left out of the latency statistics.
    pub timestamp_ns: u64,
    /// Points in the payload; must equal the payload's length.
    pub point_count: u32,
    /// Which sensor of the vehicle took the scan.
    pub sensor_id: u32,
}

/// Bits of [`LabelsHeader::flags`].
pub mod flags {
    /// Processing ended after the scan period (the latency budget): labels are valid but late.
    pub const LATE: u32 = 1;
    /// Scans were dropped (overwritten unprocessed) since the previous labels message;
    /// how many is in [`LabelsHeader::dropped_before`](super::LabelsHeader::dropped_before).
    pub const DROPPED_BEFORE: u32 = 2;
    /// The scan was refused; `error` says why and the payload holds only ignore labels.
    pub const ERROR: u32 = 4;
    /// The scan's `sequence` was not above the previous one of the same publisher (repeated
    /// or backwards); its labels are valid and no drop was counted for it.
    pub const OUT_OF_ORDER: u32 = 8;
}

/// Codes of [`LabelsHeader::error`] when [`flags::ERROR`] is set.
pub mod errors {
    /// No error.
    pub const NONE: u32 = 0;
    /// The header's `point_count` differs from the payload's length; one ignore label per
    /// payload point.
    pub const COUNT_MISMATCH: u32 = 1;
    /// The payload has more points than the sensor's maximum; no labels.
    pub const TOO_MANY_POINTS: u32 = 2;
    /// No point of the scan is valid (all non-finite, zero range or outside the field of view).
    pub const NO_VALID_POINTS: u32 = 3;
    /// Inference failed.
    pub const INFERENCE: u32 = 4;
}

/// Indices into [`LabelsHeader::stage_ns`].
pub mod stage {
    /// From the scan's arrival (wake-up) to the start of processing.
    pub const RECEIVE: usize = 0;
    /// Range projection.
    pub const PROJECT: usize = 1;
    /// Backbone network.
    pub const BACKBONE: usize = 2;
    /// Head network.
    pub const HEAD: usize = 3;
    /// Argmax over the logits.
    pub const ARGMAX: usize = 4;
    /// Per-point labels: kNN refinement (or plain unprojection) and the class lookup.
    pub const POINTS: usize = 5;
    /// Start of processing to the labels being handed to iceoryx2.
    pub const TOTAL: usize = 6;
    /// Number of stages.
    pub const COUNT: usize = 7;
    /// Row names for tables, indexed like the stages.
    pub const NAMES: [&str; COUNT] = [
        "receive",
        "project",
        "backbone",
        "head",
        "argmax",
        "points/kNN",
        "total",
    ];
}

/// Capacity of [`LabelsHeader::bundle_id`] and [`ClassesMessage::bundle_id`].
pub const BUNDLE_ID_BYTES: usize = 32;

/// Header of the labels of one scan on `P/labels`; the payload is `point_count` train ids.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::LabelsHeader")]
pub struct LabelsHeader {
    /// The scan's `sequence`.
    pub sequence: u64,
    /// The scan's `timestamp_ns`.
    pub timestamp_ns: u64,
    /// Age of the scan when processing started: receive time minus `timestamp_ns` (0 when the
    /// sender's clock is ahead).
    pub age_ns: u64,
    /// Version of the bundle that computed the labels.
    pub bundle_version: u32,
    /// Labels in the payload: the scan payload's length, or 0 for a payload over the sensor's
    /// maximum ([`errors::TOO_MANY_POINTS`]).
    pub point_count: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Scans dropped since the previous labels message (saturating at `u32::MAX`).
    pub dropped_before: u32,
    /// Per-stage times in nanoseconds, indexed by [`stage`].
    pub stage_ns: [u32; stage::COUNT],
    /// An [`errors`] code, when [`flags::ERROR`] is set.
    pub error: u32,
    /// The bundle id, UTF-8, NUL-padded (truncated at a character boundary if longer).
    pub bundle_id: [u8; BUNDLE_ID_BYTES],
}

/// Most classes [`ClassesMessage`] carries.
pub const MAX_CLASSES: usize = 32;
/// Capacity of [`WireClass::name`].
pub const CLASS_NAME_BYTES: usize = 24;

/// One output class of the served model.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::WireClass")]
pub struct WireClass {
    /// The raw SemanticKITTI id written for this class.
    pub raw_id: u32,
    /// The train id published in labels.
    pub train_id: u8,
    /// 0 background, 1 base, 2 novel.
    pub role: u8,
    /// Display colour, blue-green-red.
    pub colour_bgr: [u8; 3],
    /// Zero.
    pub reserved: [u8; 3],
    /// Class name, UTF-8, NUL-padded.
    pub name: [u8; CLASS_NAME_BYTES],
}

/// The served model's class table on `P/classes`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ClassesMessage")]
pub struct ClassesMessage {
    /// Version of the bundle these classes belong to.
    pub bundle_version: u32,
    /// Valid entries of `classes`.
    pub count: u32,
    /// The bundle id, UTF-8, NUL-padded.
    pub bundle_id: [u8; BUNDLE_ID_BYTES],
    /// The classes, in output-channel order; entries past `count` are zero.
    pub classes: [WireClass; MAX_CLASSES],
}

impl Default for ClassesMessage {
    fn default() -> Self {
        Self {
            bundle_version: 0,
            count: 0,
            bundle_id: [0; BUNDLE_ID_BYTES],
            classes: [WireClass::default(); MAX_CLASSES],
        }
    }
}

/// `text` as NUL-padded UTF-8 in `N` bytes, cut at a character boundary if longer.
pub fn fixed_str<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text of a NUL-padded fixed string (up to the first NUL; invalid UTF-8 is replaced).
pub fn read_fixed_str(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

impl ClassesMessage {
    /// The wire form of `table` for bundle `id` version `version`; `None` when the table has
    /// more than [`MAX_CLASSES`] classes.
    pub fn of(table: &ClassTable, id: &str, version: u32) -> Option<Self> {
        if table.len() > MAX_CLASSES {
            return None;
        }
        let mut msg = Self {
            bundle_version: version,
            count: table.len() as u32,
            bundle_id: fixed_str(id),
            ..Self::default()
        };
        for (slot, c) in msg.classes.iter_mut().zip(&table.channels) {
            *slot = WireClass {
                raw_id: c.raw_id,
                train_id: c.train_id,
                role: match c.role {
                    ChannelRole::Background => 0,
                    ChannelRole::Base => 1,
                    ChannelRole::Novel => 2,
                },
                colour_bgr: c.colour_bgr,
                reserved: [0; 3],
                name: fixed_str(&c.name),
            };
        }
        Some(msg)
    }
}

/// Capacity of [`HealthMessage::reason`].
pub const REASON_BYTES: usize = 96;

/// Codes of [`HealthMessage::level`].
pub mod health {
    /// Scans are labelled within the budget.
    pub const OK: u32 = 0;
    /// More than the config's `health.warn_ratio` of the window's scans were late, dropped
    /// or refused.
    pub const WARN: u32 = 1;
    /// More than `health.error_ratio` were, or no scan came for the silence period.
    pub const ERROR: u32 = 2;
}

/// The runtime's health on `P/health` (history 1, published every 500 ms) and in every
/// [`ControlResponse`]: the level over a sliding window, its figures, and what serves since
/// when.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::HealthMessage")]
pub struct HealthMessage {
    /// A [`health`] code.
    pub level: u32,
    /// Version of the served bundle.
    pub bundle_version: u32,
    /// When this assessment was made, nanoseconds since the Unix epoch.
    pub timestamp_ns: u64,
    /// Since when the level is what it is, same clock.
    pub level_since_ns: u64,
    /// Since when the served bundle serves, same clock.
    pub serving_since_ns: u64,
    /// Milliseconds since the last scan arrived.
    pub silent_ms: u64,
    /// The window the figures below cover, milliseconds.
    pub window_ms: u32,
    /// Scans received in the window.
    pub scans: u32,
    /// Of them labelled late.
    pub late: u32,
    /// Scans dropped in the window.
    pub dropped: u32,
    /// Scans answered with an error in the window.
    pub errors: u32,
    /// Zero.
    pub reserved: u32,
    /// The served bundle's id, UTF-8, NUL-padded.
    pub bundle_id: [u8; BUNDLE_ID_BYTES],
    /// Why the level is what it is, UTF-8, NUL-padded.
    pub reason: [u8; REASON_BYTES],
}

impl Default for HealthMessage {
    fn default() -> Self {
        Self {
            level: health::OK,
            bundle_version: 0,
            timestamp_ns: 0,
            level_since_ns: 0,
            serving_since_ns: 0,
            silent_ms: 0,
            window_ms: 0,
            scans: 0,
            late: 0,
            dropped: 0,
            errors: 0,
            reserved: 0,
            bundle_id: [0; BUNDLE_ID_BYTES],
            reason: [0; REASON_BYTES],
        }
    }
}

impl HealthMessage {
    /// The level's name: `ok`, `warn` or `error`.
    pub fn level_name(&self) -> &'static str {
        match self.level {
            health::OK => "ok",
            health::WARN => "warn",
            _ => "error",
        }
    }

    /// The reason text.
    pub fn reason(&self) -> String {
        read_fixed_str(&self.reason)
    }
}

/// Codes of [`ControlRequest::command`].
pub mod command {
    /// Report the served bundle, class table, counters and latency.
    pub const STATUS: u32 = 0;
    /// Load the bundle at [`ControlRequest::path`](super::ControlRequest::path), relative to
    /// the runtime's bundle root.
    pub const LOAD: u32 = 1;
    /// Go back to the bundle served before the last swap.
    pub const ROLLBACK: u32 = 2;
}

/// Codes of [`ControlResponse::answer`].
pub mod answer {
    /// Done: the requested model serves (or the status is attached).
    pub const OK: u32 = 0;
    /// Refused: `message` says why; the served model is unchanged.
    pub const REFUSED: u32 = 1;
    /// Another load or rollback is in progress; ask again when it is answered.
    pub const BUSY: u32 = 2;
    /// Not a known command, or a `load` path that is not UTF-8.
    pub const BAD_REQUEST: u32 = 3;
}

/// Capacity of [`ControlRequest::path`] and [`ControlResponse::bundle_dir`].
pub const PATH_BYTES: usize = 256;
/// Capacity of [`ControlResponse::message`].
pub const MESSAGE_BYTES: usize = 512;
/// Capacity of [`ControlResponse::backbone_id`] (a sha256 in hex).
pub const BACKBONE_ID_BYTES: usize = 64;

/// One request on `P/control`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ControlRequest")]
pub struct ControlRequest {
    /// A [`command`] code.
    pub command: u32,
    /// Zero.
    pub reserved: u32,
    /// For `load`: the bundle directory, relative to the bundle root (or absolute inside it),
    /// UTF-8, NUL-padded.
    pub path: [u8; PATH_BYTES],
}

impl ControlRequest {
    /// A `status` request.
    pub fn status() -> Self {
        Self::with(command::STATUS, "")
    }

    /// A `load` request for `path`; `None` when the path does not fit [`PATH_BYTES`].
    pub fn load(path: &str) -> Option<Self> {
        (path.len() <= PATH_BYTES).then(|| Self::with(command::LOAD, path))
    }

    /// A `rollback` request.
    pub fn rollback() -> Self {
        Self::with(command::ROLLBACK, "")
    }

    /// The `path` up to its first NUL, or the error when those bytes are not UTF-8.
    pub fn path(&self) -> Result<&str, std::str::Utf8Error> {
        let end = self
            .path
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.path.len());
        std::str::from_utf8(&self.path[..end])
    }

    fn with(command: u32, path: &str) -> Self {
        Self {
            command,
            reserved: 0,
            path: fixed_str(path),
        }
    }
}

/// Percentiles of one latency histogram, in nanoseconds.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::LatencySummary")]
pub struct LatencySummary {
    /// Observations.
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// Largest.
    pub max_ns: u64,
}

impl LatencySummary {
    /// The summary of `h`.
    pub fn of(h: &Histogram) -> Self {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        Self {
            count: h.count(),
            p50_ns: ns(h.quantile(0.5)),
            p90_ns: ns(h.quantile(0.9)),
            p99_ns: ns(h.quantile(0.99)),
            max_ns: ns(h.max()),
        }
    }
}

/// The runtime's answer on `P/control`: the outcome, and the state after it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ControlResponse")]
pub struct ControlResponse {
    /// An [`answer`] code.
    pub answer: u32,
    /// Swaps (loads and rollbacks) applied since the runtime started.
    pub swaps: u32,
    /// Why a request was refused, or what was done; UTF-8, NUL-padded.
    pub message: [u8; MESSAGE_BYTES],
    /// Directory of the bundle served now; UTF-8, NUL-padded.
    pub bundle_dir: [u8; PATH_BYTES],
    /// sha256 of the backbone served now.
    pub backbone_id: [u8; BACKBONE_ID_BYTES],
    /// Scans taken from `P/scans`.
    pub received: u64,
    /// Labels messages published.
    pub published: u64,
    /// Scans overwritten before they were processed.
    pub dropped: u64,
    /// Scans answered with an error flag.
    pub errors: u64,
    /// Labels published after the budget.
    pub late: u64,
    /// Scans whose labels could not be loaned or sent (shared memory exhausted).
    pub send_failures: u64,
    /// Scans flagged [`flags::OUT_OF_ORDER`].
    pub out_of_order: u64,
    /// Times scans came from a new publisher (a restarted sender).
    pub publisher_changes: u64,
    /// Processing time per scan (receive to publish).
    pub total: LatencySummary,
    /// Scan age at publication (labels handed over minus the scan's timestamp).
    pub end_to_end: LatencySummary,
    /// Verifying, building and warming the model of the last swap, nanoseconds (0 before any).
    pub last_load_ns: u64,
    /// The class table served now, with the bundle id and version.
    pub classes: ClassesMessage,
    /// The last health assessment.
    pub health: HealthMessage,
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            answer: answer::OK,
            swaps: 0,
            message: [0; MESSAGE_BYTES],
            bundle_dir: [0; PATH_BYTES],
            backbone_id: [0; BACKBONE_ID_BYTES],
            received: 0,
            published: 0,
            dropped: 0,
            errors: 0,
            late: 0,
            send_failures: 0,
            out_of_order: 0,
            publisher_changes: 0,
            total: LatencySummary::default(),
            end_to_end: LatencySummary::default(),
            last_load_ns: 0,
            classes: ClassesMessage::default(),
            health: HealthMessage::default(),
        }
    }
}

impl ControlResponse {
    /// Whether the request was carried out.
    pub fn is_ok(&self) -> bool {
        self.answer == answer::OK
    }

    /// The message text.
    pub fn message(&self) -> String {
        read_fixed_str(&self.message)
    }

    /// The served bundle's id.
    pub fn bundle_id(&self) -> String {
        read_fixed_str(&self.classes.bundle_id)
    }

    /// The served bundle's directory.
    pub fn bundle_dir(&self) -> String {
        read_fixed_str(&self.bundle_dir)
    }

    /// The served backbone's id.
    pub fn backbone_id(&self) -> String {
        read_fixed_str(&self.backbone_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_are_the_documented_ones() {
        assert_eq!(size_of::<crate::Point>(), 16);
        assert_eq!(size_of::<ScanHeader>(), 24);
        assert_eq!(align_of::<ScanHeader>(), 8);
        assert_eq!(size_of::<LabelsHeader>(), 104);
        assert_eq!(size_of::<WireClass>(), 36);
        assert_eq!(
            size_of::<ClassesMessage>(),
            8 + BUNDLE_ID_BYTES + MAX_CLASSES * 36
        );
    }

    #[test]
    fn fixed_strings_round_trip_and_cut_at_char_boundaries() {
        let s: [u8; 8] = fixed_str("road");
        assert_eq!(read_fixed_str(&s), "road");
        let cut: [u8; 5] = fixed_str("abcdé");
        assert_eq!(read_fixed_str(&cut), "abcd");
        let full: [u8; 4] = fixed_str("abcdef");
        assert_eq!(read_fixed_str(&full), "abcd");
    }

    #[test]
    fn class_table_to_wire() {
        let classes = crate::classes::DatasetClasses::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs/semantic-kitti.toml"),
        )
        .unwrap();
        let table = ClassTable::with_novel(&classes);
        let msg = ClassesMessage::of(&table, "synth-base", 2).unwrap();
        assert_eq!(msg.count as usize, table.len());
        assert_eq!(read_fixed_str(&msg.bundle_id), "synth-base");
        let last = &msg.classes[table.len() - 1];
        assert_eq!(
            read_fixed_str(&last.name),
            table.channels[table.len() - 1].name
        );
        assert_eq!(last.role, 2);
        assert_eq!(msg.classes[table.len()], WireClass::default());
    }

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(size_of::<ControlRequest>(), 8 + PATH_BYTES);
        assert_eq!(size_of::<LatencySummary>(), 40);
        assert_eq!(align_of::<ControlResponse>(), 8);
        assert_eq!(
            size_of::<ControlResponse>(),
            8 + MESSAGE_BYTES
                + PATH_BYTES
                + BACKBONE_ID_BYTES
                + 8 * 8
                + 2 * 40
                + 8
                + size_of::<ClassesMessage>()
                + size_of::<HealthMessage>()
        );
        assert_eq!(
            size_of::<HealthMessage>(),
            8 + 4 * 8 + 6 * 4 + BUNDLE_ID_BYTES + REASON_BYTES
        );
        assert_eq!(align_of::<HealthMessage>(), 8);
    }

    #[test]
    fn requests_carry_their_path_or_refuse_long_ones() {
        let r = ControlRequest::load("tuned-v2").unwrap();
        assert_eq!(r.command, command::LOAD);
        assert_eq!(read_fixed_str(&r.path), "tuned-v2");
        assert_eq!(r.path(), Ok("tuned-v2"));
        assert!(ControlRequest::load(&"x".repeat(PATH_BYTES + 1)).is_none());
        let mut bad = r;
        bad.path[0] = 0xff;
        assert!(bad.path().is_err());
        assert_eq!(ControlRequest::rollback().command, command::ROLLBACK);
    }
}
