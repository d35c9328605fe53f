//! Channel dropout with reproducible masks.
//!
//! burn's device RNG is one stream per process. When the trainer runs the parts of a batch on
//! several threads (see `train::replicas`), the threads would draw their masks from it in
//! whatever order they happen to run, and a seeded run would not repeat. Each thread here has
//! its own mask stream instead, which the trainer restarts at a key of (seed, step, part)
//! before every forward: the masks of a run depend on its seed and its schedule only.

use std::cell::RefCell;

use burn::module::{Flag, Module, Param};
use burn::tensor::{Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::seed::combine;

thread_local! {
    /// This thread's mask stream; threads that never restart it start from key 0.
    static MASKS: RefCell<ChaCha8Rng> = RefCell::new(ChaCha8Rng::seed_from_u64(0));
}

/// Restarts the calling thread's dropout masks at the key (`seed`, `step`, `part`): the
/// forward pass that follows on this thread draws the same masks every time it is given
/// the same key.
pub fn restart_masks(seed: u64, step: u64, part: u64) {
    let key = combine(&[seed, step, part]);
    MASKS.with(|m| *m.borrow_mut() = ChaCha8Rng::seed_from_u64(key));
}

/// `count` draws of "keep" (probability `keep`) as 0 / 1, from the calling thread's stream.
fn keep_mask(count: usize, keep: f64) -> Vec<f32> {
    MASKS.with(|m| {
        let mut rng = m.borrow_mut();
        (0..count)
            .map(|_| f32::from(u8::from(rng.random::<f64>() < keep)))
            .collect()
    })
}

/// Channel dropout (PyTorch `Dropout2d`, as SalsaNext uses): zeroes whole channels with
/// probability `prob` and rescales the rest by `1 / (1 - prob)`. Active only in training
/// mode on an autodiff device (like burn's `Dropout`); `Module::valid` turns it off.
#[derive(Module, Debug)]
pub struct Dropout2d {
    /// Probability of dropping a channel.
    pub prob: f64,
    /// Training flag, cleared by `Module::valid`.
    pub training: Param<Flag>,
}

impl Dropout2d {
    /// A channel dropout with drop probability `prob` (in `[0, 1)`, checked by the config).
    pub fn new(prob: f64) -> Self {
        Self {
            prob,
            training: Param::from_bool(true),
        }
    }

    /// Applies the dropout to `[B, C, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        if self.prob == 0.0 || !self.training.is_enabled() || !x.device().is_autodiff() {
            return x;
        }
        let [b, c, _, _] = x.dims();
        let keep = 1.0 - self.prob;
        let mask = Tensor::<4>::from_data(
            TensorData::new(keep_mask(b * c, keep), [b, c, 1, 1]),
            &x.device(),
        );
        x * mask.mul_scalar(1.0 / keep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn masked(key: (u64, u64, u64)) -> Vec<f32> {
        restart_masks(key.0, key.1, key.2);
        let x = Tensor::<4>::ones([2, 64, 1, 1], &Device::flex().autodiff());
        Dropout2d::new(0.5)
            .forward(x)
            .try_into_vec_as::<f32>()
            .unwrap()
    }

    #[test]
    fn masks_repeat_per_key_and_differ_between_keys() {
        let a = masked((1, 7, 0));
        assert_eq!(a, masked((1, 7, 0)));
        assert_ne!(a, masked((1, 7, 1)));
        assert_ne!(a, masked((1, 8, 0)));
        assert_ne!(a, masked((2, 7, 0)));
        // Kept channels are rescaled by 1 / keep; about half are dropped.
        assert!(a.iter().all(|&v| v == 0.0 || v == 2.0));
        let kept = a.iter().filter(|&&v| v == 2.0).count();
        assert!((32..=96).contains(&kept), "{kept} of 128 kept");
        // Another thread with the same key draws the same masks.
        let other = std::thread::spawn(|| masked((1, 7, 0))).join().unwrap();
        assert_eq!(a, other);
    }

    #[test]
    fn inference_is_the_identity() {
        let x = Tensor::<4>::ones([1, 8, 2, 2], &Device::flex());
        let y = Dropout2d::new(0.5).forward(x.clone());
        assert_eq!(
            y.try_into_vec_as::<f32>().unwrap(),
            x.try_into_vec_as::<f32>().unwrap()
        );
    }
}
