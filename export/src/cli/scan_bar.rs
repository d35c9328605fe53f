//! The progress bar of the commands that go through a dataset scan by scan (`eval`,
//! `predict`).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of scans done, shown once the number of scans is known.
pub struct ScanBar {
    bar: ProgressBar,
    label: String,
}

impl ScanBar {
    /// A bar labelled `label` (what is being done to the scans).
    pub fn new(label: impl Into<String>) -> Self {
        Self {
            bar: ProgressBar::hidden(),
            label: label.into(),
        }
    }

    /// `done` of `frames` scans are done (0: starting).
    pub fn update(&mut self, done: usize, frames: usize) {
        if done == 0 {
            self.bar = ProgressBar::new(frames as u64);
            let template = format!(
                "{} {{bar:30}} {{pos}}/{{len}} scans {{per_sec}} eta {{eta}}",
                self.label
            );
            if let Ok(style) = ProgressStyle::with_template(&template) {
                self.bar.set_style(style);
            }
        } else {
            self.bar.set_position(done as u64);
        }
        if done == frames {
            self.bar.finish_and_clear();
        }
    }
}
