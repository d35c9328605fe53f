//! End-to-end tests across export and runtime, in one binary: every test binary links burn and
//! tract, so one binary instead of four saves minutes of linking and gigabytes of disk.

mod bundle;
mod finetune;
mod focused_crops;
mod live_swap;
mod predictions;
mod real_scans;
mod segmenter;
mod synth_dataset;
mod train_base;
mod upgrade;
