//! A training run as base training, few-shot adaptation, evaluation and export all see it,
//! below each of them: the config a run is trained from ([`config`]), the device it runs on
//! ([`device`]), the inputs prepared from the config and the dataset ([`prepare`]), its
//! directory of plain files ([`dir`]: state, data statistics, metrics log) and its
//! checkpoints ([`checkpoint`]: the model and optimiser state, a whole saved run).

pub mod checkpoint;
pub mod config;
pub mod device;
pub mod dir;
pub mod prepare;
