//! The runtime's health over a sliding window, like a diagnostics node's ok / warn / error:
//! what share of the scans the publisher sent in the window ended late, dropped or with an
//! error, and whether scans stopped coming. Assessed on the serving loop's interval tick from
//! snapshots of the counters kept in a fixed ring, so nothing here allocates.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::config::InvalidValue;
use crate::ipc::wire::{BUNDLE_ID_BYTES, HealthMessage, fixed_str};

use super::hot_path::ServeStats;

/// Ticks the ring keeps: the longest window at the serving loop's 500 ms tick is 30 s.
const RING: usize = 64;

/// How health is judged (`[health]` in the runtime config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HealthConfig {
    /// The window, seconds (1 to 30).
    pub window_s: u32,
    /// `warn` when more than this share of the window's scans were late, dropped or errors.
    pub warn_ratio: f64,
    /// `error` when more than this share were, or when no scan came for the silence period.
    pub error_ratio: f64,
}

impl Default for HealthConfig {
    fn default() -> Self {
        Self {
            window_s: 10,
            warn_ratio: 0.01,
            error_ratio: 0.2,
        }
    }
}

impl HealthConfig {
    /// Checks every key.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if !(1..=30).contains(&self.window_s) {
            return Err(InvalidValue::new(
                "health.window_s",
                format!("{} is not in 1..=30", self.window_s),
            ));
        }
        let ratio = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        if !ratio(self.warn_ratio) || !ratio(self.error_ratio) || self.warn_ratio > self.error_ratio
        {
            return Err(InvalidValue::new(
                "health.warn_ratio",
                format!(
                    "warn_ratio {} and error_ratio {} must lie in [0, 1] with warn_ratio <= error_ratio",
                    self.warn_ratio, self.error_ratio
                ),
            ));
        }
        Ok(())
    }
}

/// Health levels, as [`HealthMessage::level`](crate::ipc::wire::HealthMessage::level) carries them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Within the budget.
    Ok = 0,
    /// Some scans late, dropped or refused.
    Warn = 1,
    /// Many scans late, dropped or refused, or no scans at all.
    Error = 2,
}

/// The counters at one tick.
#[derive(Debug, Clone, Copy)]
struct Snapshot {
    at: Instant,
    received: u64,
    late: u64,
    dropped: u64,
    errors: u64,
}

impl Snapshot {
    fn of(at: Instant, s: &ServeStats) -> Self {
        Self {
            at,
            received: s.received,
            late: s.late,
            dropped: s.dropped,
            errors: s.errors,
        }
    }
}

/// What one assessment found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Assessment {
    /// The level.
    pub level: Level,
    /// The window the figures cover (shorter until the runtime has run that long).
    pub window: Duration,
    /// Scans received in the window.
    pub scans: u64,
    /// Of them labelled late.
    pub late: u64,
    /// Scans dropped in the window.
    pub dropped: u64,
    /// Scans answered with an error in the window.
    pub errors: u64,
    /// Time since the last scan arrived (since start before the first).
    pub silent: Duration,
    /// When the level last changed.
    pub since: Instant,
}

impl Assessment {
    /// Why the level is what it is, in words.
    pub fn reason(&self, silence: Duration) -> String {
        let sent = self.scans + self.dropped;
        if self.silent > silence {
            format!("no scan for {:.1} s", self.silent.as_secs_f64())
        } else {
            format!(
                "{} late, {} dropped, {} errors of {sent} scans in the last {:.0} s",
                self.late,
                self.dropped,
                self.errors,
                self.window.as_secs_f64()
            )
        }
    }
}

impl Assessment {
    /// The wire form, at `now` (`now_ns` on the epoch clock), for the bundle of wire id
    /// `bundle.0` and version `bundle.1` serving since `serving_since_ns`.
    pub fn message(
        &self,
        now: Instant,
        now_ns: u64,
        bundle: ([u8; BUNDLE_ID_BYTES], u32),
        serving_since_ns: u64,
        silence: Duration,
    ) -> HealthMessage {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let count = |n: u64| u32::try_from(n).unwrap_or(u32::MAX);
        HealthMessage {
            level: self.level as u32,
            bundle_version: bundle.1,
            timestamp_ns: now_ns,
            level_since_ns: now_ns.saturating_sub(ns(now.saturating_duration_since(self.since))),
            serving_since_ns,
            silent_ms: u64::try_from(self.silent.as_millis()).unwrap_or(u64::MAX),
            window_ms: u32::try_from(self.window.as_millis()).unwrap_or(u32::MAX),
            scans: count(self.scans),
            late: count(self.late),
            dropped: count(self.dropped),
            errors: count(self.errors),
            reserved: 0,
            bundle_id: bundle.0,
            reason: fixed_str(&self.reason(silence)),
        }
    }
}

/// The sliding window of counters and the level it gives.
#[derive(Debug)]
pub struct HealthMonitor {
    config: HealthConfig,
    silence: Duration,
    ring: [Option<Snapshot>; RING],
    next: usize,
    started: Instant,
    level: Level,
    since: Instant,
}

impl HealthMonitor {
    /// A monitor judging by `config`, calling the publisher silent after `silence`.
    pub fn new(config: HealthConfig, silence: Duration, now: Instant) -> Self {
        Self {
            config,
            silence,
            ring: [None; RING],
            next: 0,
            started: now,
            level: Level::Ok,
            since: now,
        }
    }

    /// Takes the counters `stats` at `now` (the last scan arrived at `last_scan`) and judges
    /// the window that ends there.
    pub fn assess(
        &mut self,
        now: Instant,
        stats: &ServeStats,
        last_scan: Option<Instant>,
    ) -> Assessment {
        let current = Snapshot::of(now, stats);
        let window = Duration::from_secs(u64::from(self.config.window_s));
        let oldest = self
            .ring
            .iter()
            .flatten()
            .filter(|s| now.saturating_duration_since(s.at) <= window)
            .min_by_key(|s| s.at)
            .copied()
            .unwrap_or(current);
        self.ring[self.next] = Some(current);
        self.next = (self.next + 1) % RING;
        let delta = |f: fn(&Snapshot) -> u64| f(&current).saturating_sub(f(&oldest));
        let (scans, late, dropped, errors) = (
            delta(|s| s.received),
            delta(|s| s.late),
            delta(|s| s.dropped),
            delta(|s| s.errors),
        );
        let silent = now.saturating_duration_since(last_scan.unwrap_or(self.started));
        let sent = scans.saturating_add(dropped);
        let bad = late.saturating_add(dropped).saturating_add(errors);
        let share = if sent == 0 {
            0.0
        } else {
            bad as f64 / sent as f64
        };
        let level = if silent > self.silence || share > self.config.error_ratio {
            Level::Error
        } else if share > self.config.warn_ratio {
            Level::Warn
        } else {
            Level::Ok
        };
        if level != self.level {
            self.level = level;
            self.since = now;
        }
        Assessment {
            level,
            window: now.saturating_duration_since(oldest.at),
            scans,
            late,
            dropped,
            errors,
            silent,
            since: self.since,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(received: u64, late: u64, dropped: u64) -> ServeStats {
        ServeStats {
            received,
            late,
            dropped,
            ..ServeStats::default()
        }
    }

    #[test]
    fn the_level_follows_the_window_and_silence() {
        let t0 = Instant::now();
        let config = HealthConfig::default();
        let mut m = HealthMonitor::new(config, Duration::from_secs(1), t0);
        let tick = |k: u32| t0 + Duration::from_millis(500) * k;
        // 10 Hz, all on time.
        let mut a = m.assess(tick(1), &stats(5, 0, 0), Some(tick(1)));
        for k in 2..=20 {
            a = m.assess(tick(k), &stats(5 * u64::from(k), 0, 0), Some(tick(k)));
        }
        assert_eq!((a.level, a.scans), (Level::Ok, 95));
        // 5 late of the next 10 s: 5 % -> warn.
        for k in 21..=40 {
            let late = u64::from(k - 20) / 4;
            a = m.assess(tick(k), &stats(5 * u64::from(k), late, 0), Some(tick(k)));
        }
        assert_eq!((a.level, a.late), (Level::Warn, 5));
        let warned = a.since;
        // Half the scans dropped -> error.
        a = m.assess(tick(41), &stats(205, 5, 200), Some(tick(41)));
        assert_eq!(a.level, Level::Error);
        assert!(a.since > warned);
        // Ten quiet seconds later the window is clean, but no scan came: still error.
        a = m.assess(tick(61), &stats(205, 5, 200), Some(tick(41)));
        assert_eq!((a.level, a.scans), (Level::Error, 0));
        assert!(
            a.reason(Duration::from_secs(1))
                .starts_with("no scan for 10.0 s")
        );
    }

    #[test]
    fn bad_thresholds_name_their_key() {
        let c = HealthConfig {
            warn_ratio: 0.5,
            error_ratio: 0.1,
            ..HealthConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "health.warn_ratio");
        let c = HealthConfig {
            window_s: 0,
            ..HealthConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "health.window_s");
    }
}
