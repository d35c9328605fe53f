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
//! | `P/control`        | request-response | [`ControlRequest`](super::control::ControlRequest) | [`ControlResponse`](super::control::ControlResponse) | `lidarseg::ControlRequest`, `lidarseg::ControlResponse` |
//! | `P/control/event`  | event            | —                | —                | — |
//!
//! A client that sends scans: open `P/scans` with `subscriber_max_buffer_size(1)`,
//! `enable_safe_overflow(true)` and `max_publishers(1)`, loan a slice of `point_count`
//! points, write them in place, fill the header, send, then `notify()` on `P/scans/event`.
//! A client that reads labels: subscribe to `P/labels` and wait on `P/labels/event`; each
//! labels message has exactly `point_count` labels, one train id per point of the scan with
//! the same `sequence`, in the scan's point order. `P/classes` keeps the last class table
//! (history 1) so a late joiner can name the train ids.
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

use iceoryx2::prelude::ZeroCopySend;

use crate::class_table::{ChannelRole, ClassTable};

/// Header of one scan on `P/scans`; the payload is `point_count` [`Point`](crate::Point)s.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ScanHeader")]
pub struct ScanHeader {
    /// The sender's scan counter, increasing by one per scan; gaps are counted as drops.
    pub sequence: u64,
    /// Acquisition time, nanoseconds since the Unix epoch (the sender's clock).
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
}

/// Codes of [`LabelsHeader::error`] when [`flags::ERROR`] is set.
pub mod errors {
    /// No error.
    pub const NONE: u32 = 0;
    /// The header's `point_count` differs from the payload's length.
    pub const COUNT_MISMATCH: u32 = 1;
    /// More points than the sensor's maximum.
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
    /// Labels in the payload (= the scan's point count, 0 for a count-mismatch error).
    pub point_count: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Scans dropped since the previous labels message.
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
}
