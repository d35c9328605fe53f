//! `lidarseg-export synth`: a synthetic SemanticKITTI.
//!
//! A simulated 64-beam LiDAR (any [`SensorConfig`]) drives through procedural streets and the
//! scans are written in the SemanticKITTI layout with raw label ids and instance ids. The
//! pieces, by module: [`geometry`] and [`shapes`] (primitives and their ray intersection),
//! [`materials`] (remission and ray behaviour), [`objects`] (cars, people, cyclists, trees,
//! poles, buildings...), [`streets`] (the street grid and its ground classes), [`scene`]
//! (static content of the blocks), [`trajectory`] (ego route, speed and poses), [`traffic`]
//! (moving agents), [`raycast`] (the sensor), [`writer`] (files), [`rng`] (seeding).
//!
//! Determinism: every random draw comes from a stream keyed by (seed, sequence, item,
//! purpose), so the files depend only on the arguments, not on thread scheduling. A
//! sequence's frame count is part of its world (the route is as long as the drive needs and
//! the traffic is spread over its duration), so the same sequence with another frame count
//! is another drive.

pub mod geometry;
pub mod labels;
pub mod materials;
pub mod objects;
pub mod raycast;
pub mod rng;
pub mod scene;
pub mod shapes;
pub mod streets;
pub mod traffic;
pub mod trajectory;
pub mod writer;

use std::path::{Path, PathBuf};
use std::time::Instant;

use lidarseg_runtime::Point;
use lidarseg_runtime::scan::dataset::sequence_dir;
use lidarseg_runtime::scan::file::ScanFileError;
use lidarseg_runtime::scan::sensor::SensorConfig;
use rayon::prelude::*;

use self::objects::Object;
use self::raycast::SensorModel;
use self::rng::{Purpose, key, stream};
use self::streets::StreetGrid;
use self::traffic::Agent;
use self::trajectory::{EgoState, Route, SpeedProfile};

/// Frames per sequence by default: 10 training sequences of 200 give 2000 training scans,
/// enough for base training within the CPU budget and for 100-shot sampling of every novel
/// class.
pub const DEFAULT_FRAMES: u32 = 200;

/// Frames of a validation sequence by default.
///
/// One drive of 200 frames meets only a handful of trucks, buses and parked motorcycles, so
/// its share of those classes is luck: sequence 08 at 200 frames once held 0.016% truck
/// points against 0.80% in the training split, 3950 points in all, and its truck IoU
/// measured a few distant instances. At 600 frames it holds 0.91% truck, 0.36% other-vehicle
/// and 0.19% motorcycle (training: 0.79%, 0.42%, 0.11%). Real SemanticKITTI's sequence 08 is
/// 4071 of its 23201 labelled scans, 18%; 600 of 2600 is 23%.
pub const DEFAULT_VALID_FRAMES: u32 = 600;

/// Sensor revolutions between two written frames by default: at 10 Hz frames are 0.3 s and
/// a few metres apart, so 200 frames cover more street than 20 s of consecutive scans.
/// `--stride 1` gives consecutive scans like the real dataset.
pub const DEFAULT_STRIDE: u32 = 3;

/// The file in the output root that records the arguments a dataset was generated with.
pub const MARKER: &str = "synth.txt";

/// Why generation failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A `--sequences` list could not be parsed.
    #[error("bad sequence list `{spec}`: {reason} (expected e.g. `00-10`, `8` or `0,3,8-10`)")]
    BadSequences {
        /// The list as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A setting is out of range.
    #[error("{name} = {value}: {reason}")]
    BadSetting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The output directory holds something else and `--force` was not given.
    #[error("{path}: {reason}; pass --force to replace the sequences being generated")]
    NotEmpty {
        /// The output directory.
        path: PathBuf,
        /// What is there.
        reason: String,
    },
    /// A directory could not be created or removed.
    #[error("{path}: {source}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] ScanFileError),
    /// A scan came out with more points than the sensor config allows.
    #[error(
        "sequence {sequence:02} frame {frame}: {points} points exceed the sensor's max_points {max}"
    )]
    TooManyPoints {
        /// Sequence.
        sequence: u32,
        /// Frame.
        frame: u32,
        /// Points simulated.
        points: usize,
        /// The sensor's limit.
        max: usize,
    },
}

/// Parses a sequence list: numbers and inclusive ranges separated by commas, e.g. `00-10`,
/// `8`, `0,3,8-10`. The result is sorted and without duplicates.
pub fn parse_sequences(spec: &str) -> Result<Vec<u32>, SynthError> {
    let bad = |reason: String| SynthError::BadSequences {
        spec: spec.to_string(),
        reason,
    };
    let num = |s: &str| {
        s.trim()
            .parse::<u32>()
            .map_err(|_| bad(format!("`{}` is not a sequence number", s.trim())))
    };
    let mut out = Vec::new();
    for item in spec.split(',') {
        if item.trim().is_empty() {
            return Err(bad("empty item".into()));
        }
        match item.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(bad(format!("range {a}-{b} is decreasing")));
                }
                out.extend(a..=b);
            }
            None => out.push(num(item)?),
        }
    }
    out.sort_unstable();
    out.dedup();
    if out.iter().any(|&s| s > 99) {
        return Err(bad("sequence numbers go up to 99".into()));
    }
    Ok(out)
}

/// Everything `synth` needs.
#[derive(Debug, Clone)]
pub struct SynthConfig {
    /// Output root; sequences go to `OUT/sequences/NN`.
    pub out: PathBuf,
    /// Sequences to generate.
    pub sequences: Vec<u32>,
    /// Frames per sequence, except those in `valid`.
    pub frames: u32,
    /// Sequences that get `valid_frames` frames instead of `frames` (the validation split,
    /// which needs enough rare-class instances to measure them).
    pub valid: Vec<u32>,
    /// Frames of each sequence in `valid`.
    pub valid_frames: u32,
    /// Dataset seed.
    pub seed: u64,
    /// Sensor revolutions between written frames.
    pub stride: u32,
    /// The simulated sensor.
    pub sensor: SensorConfig,
    /// Replace existing different data in `out`.
    pub force: bool,
}

impl SynthConfig {
    /// Seconds between two written frames.
    pub fn frame_interval(&self) -> f64 {
        f64::from(self.stride) / f64::from(self.sensor.rate_hz)
    }

    /// Frames of `sequence`.
    pub fn frames_of(&self, sequence: u32) -> u32 {
        if self.valid.contains(&sequence) {
            self.valid_frames
        } else {
            self.frames
        }
    }

    /// Scans a run writes.
    pub fn total_frames(&self) -> u64 {
        self.sequences
            .iter()
            .map(|&s| u64::from(self.frames_of(s)))
            .sum()
    }

    /// The marker text recording these arguments.
    pub fn marker_text(&self) -> String {
        let list = |seqs: &[u32]| {
            let names: Vec<String> = seqs.iter().map(|s| format!("{s:02}")).collect();
            names.join(", ")
        };
        format!(
            "# written by lidarseg-export synth; regenerating with the same arguments is allowed\n\
             generator = \"lidarseg-export synth {}\"\nseed = {}\nframes = {}\n\
             valid = [{}]\nvalid_frames = {}\nstride = {}\nsensor = \"{}\"\nsequences = [{}]\n",
            env!("CARGO_PKG_VERSION"),
            self.seed,
            self.frames,
            list(&self.valid),
            self.valid_frames,
            self.stride,
            self.sensor.name,
            list(&self.sequences)
        )
    }

    fn validate(&self) -> Result<(), SynthError> {
        if self.frames == 0 {
            return Err(SynthError::BadSetting {
                name: "frames",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.valid_frames == 0 && self.sequences.iter().any(|s| self.valid.contains(s)) {
            return Err(SynthError::BadSetting {
                name: "valid-frames",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.stride == 0 {
            return Err(SynthError::BadSetting {
                name: "stride",
                value: "0".into(),
                reason: "must be at least 1",
            });
        }
        if self.sequences.is_empty() {
            return Err(SynthError::BadSetting {
                name: "sequences",
                value: String::new(),
                reason: "must name at least one sequence",
            });
        }
        Ok(())
    }
}

/// What a run produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthSummary {
    /// Scans written.
    pub scans: usize,
    /// Points written.
    pub points: u64,
    /// Wall time of the whole run, seconds.
    pub seconds: f64,
}

impl SynthSummary {
    /// Scans per second of wall time.
    pub fn scans_per_second(&self) -> f64 {
        self.scans as f64 / self.seconds.max(1e-9)
    }
}

/// A sequence's world: street grid, route, ego states, static objects and traffic.
#[derive(Debug, Clone)]
pub struct SequenceScene {
    /// Sequence number.
    pub sequence: u32,
    /// Dataset seed.
    pub seed: u64,
    /// The street grid.
    pub grid: StreetGrid,
    /// The ego route.
    pub route: Route,
    /// The ego state of every frame.
    pub egos: Vec<EgoState>,
    /// Static objects near the route.
    pub statics: Vec<Object>,
    /// Moving agents.
    pub agents: Vec<Agent>,
}

impl SequenceScene {
    /// Builds the world of `sequence` for `frames` frames `dt` seconds apart.
    pub fn build(seed: u64, sequence: u32, frames: u32, dt: f64, model: &SensorModel) -> Self {
        let grid = StreetGrid::generate(seed, sequence);
        let mut speed_rng = stream(seed, sequence, 1, Purpose::Route);
        let profile = SpeedProfile::generate(&mut speed_rng);
        let need = trajectory::length_needed(&profile, frames, dt);
        let route = Route::generate(&grid, seed, sequence, need);
        let lane = grid.along_x[grid.origin_street()].lane_width;
        let egos = trajectory::ego_states(
            &route,
            &profile,
            frames,
            dt,
            -lane * 0.5,
            model.mount_height,
        );
        let mut inst = scene::Instances::default();
        let statics = scene::static_objects(
            &grid,
            &route,
            seed,
            sequence,
            model.max_range() + 10.0,
            &mut inst,
        );
        let duration = (f64::from(frames) * dt) as f32;
        let agents = traffic::generate(seed, sequence, &route, lane, duration, &mut inst);
        Self {
            sequence,
            seed,
            grid,
            route,
            egos,
            statics,
            agents,
        }
    }

    /// Simulates frame `frame` into `points` and `labels`.
    pub fn scan(
        &self,
        frame: u32,
        model: &SensorModel,
        points: &mut Vec<Point>,
        labels: &mut Vec<u32>,
    ) {
        let ego = &self.egos[frame as usize];
        let moving = traffic::objects_at(&self.agents, &self.grid, &self.route, ego, self.seed);
        let reach = model.max_range();
        let objects: Vec<&Object> = self
            .statics
            .iter()
            .chain(moving.iter())
            .filter(|o| o.centre.dist_xy(ego.position) - o.radius < reach)
            .collect();
        let frame_key = key(self.seed, self.sequence, u64::from(frame), Purpose::Sensor);
        let mut rng = stream(self.seed, self.sequence, u64::from(frame), Purpose::Sensor);
        raycast::scan(
            model, &self.grid, &objects, ego, frame_key, &mut rng, points, labels,
        );
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Decides whether `cfg.out` may be written: empty or absent, or holding a dataset generated
/// with the same arguments (regeneration), or `force`, which removes the sequence
/// directories about to be generated (and nothing else).
fn prepare_output(cfg: &SynthConfig) -> Result<(), SynthError> {
    let out = &cfg.out;
    let marker = out.join(MARKER);
    let non_empty = out.is_dir() && std::fs::read_dir(out).map_err(io(out))?.next().is_some();
    if non_empty {
        let same = std::fs::read_to_string(&marker).is_ok_and(|m| m == cfg.marker_text());
        if !same {
            if !cfg.force {
                let reason = if marker.is_file() {
                    format!("holds a synthetic dataset made with other arguments (see {MARKER})")
                } else {
                    "is not empty and holds no synthetic dataset marker".to_string()
                };
                return Err(SynthError::NotEmpty {
                    path: out.clone(),
                    reason,
                });
            }
            for &s in &cfg.sequences {
                let dir = sequence_dir(out, s);
                if dir.exists() {
                    std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
                }
            }
        }
    }
    for &s in &cfg.sequences {
        let dir = sequence_dir(out, s);
        for sub in ["velodyne", "labels"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(io(&d))?;
        }
    }
    lidarseg_runtime::fs::write_atomic(&marker, cfg.marker_text().as_bytes())
        .map_err(ScanFileError::from)?;
    Ok(())
}

/// Generates the dataset of `cfg`, calling `progress` once per scan written. Frames of all
/// sequences are simulated in parallel (rayon).
pub fn generate(
    cfg: &SynthConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<SynthSummary, SynthError> {
    let start = Instant::now();
    cfg.validate()?;
    prepare_output(cfg)?;
    let model = SensorModel::new(&cfg.sensor);
    let dt = cfg.frame_interval();
    let scenes: Vec<SequenceScene> = cfg
        .sequences
        .par_iter()
        .map(|&s| SequenceScene::build(cfg.seed, s, cfg.frames_of(s), dt, &model))
        .collect();
    for sc in &scenes {
        writer::write_sequence_files(&sequence_dir(&cfg.out, sc.sequence), &sc.egos)?;
    }
    let jobs: Vec<(usize, u32)> = (0..scenes.len())
        .flat_map(|i| (0..cfg.frames_of(scenes[i].sequence)).map(move |f| (i, f)))
        .collect();
    let max = cfg.sensor.max_points;
    let points: u64 = jobs
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(pts, lbl), &(i, f)| -> Result<u64, SynthError> {
                let sc = &scenes[i];
                sc.scan(f, &model, pts, lbl);
                if pts.len() > max {
                    return Err(SynthError::TooManyPoints {
                        sequence: sc.sequence,
                        frame: f,
                        points: pts.len(),
                        max,
                    });
                }
                writer::write_frame(&sequence_dir(&cfg.out, sc.sequence), f, pts, lbl)?;
                progress();
                Ok(pts.len() as u64)
            },
        )
        .try_reduce(|| 0, |a, b| Ok(a + b))?;
    Ok(SynthSummary {
        scans: jobs.len(),
        points,
        seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_lists() {
        assert_eq!(
            parse_sequences("00-10").unwrap(),
            (0..=10).collect::<Vec<_>>()
        );
        assert_eq!(parse_sequences("8").unwrap(), vec![8]);
        assert_eq!(parse_sequences("0,3,8-10").unwrap(), vec![0, 3, 8, 9, 10]);
        assert_eq!(parse_sequences("3,3,1").unwrap(), vec![1, 3]);
        for bad in ["", "a", "5-2", "1,,2", "100"] {
            assert!(parse_sequences(bad).is_err(), "{bad}");
        }
        let e = parse_sequences("5-2").unwrap_err().to_string();
        assert!(e.contains("5-2") && e.contains("decreasing"), "{e}");
    }
}
