//! The compute device a run trains and evaluates on, chosen at build time: burn's CPU
//! backend (`flex`) by default; a GPU backend when export is built with the `cuda` or `wgpu`
//! feature.

use burn::tensor::Device;

/// The device for inference.
pub fn inference_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(all(feature = "wgpu", not(feature = "cuda")))]
    {
        Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)
    }
    #[cfg(not(any(feature = "cuda", feature = "wgpu")))]
    {
        Device::flex()
    }
}

/// The device for training: the inference device with autodiff.
pub fn training_device() -> Device {
    inference_device().autodiff()
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::optim::{GradientsParams, SgdConfig};
    use burn::tensor::{Device, Distribution, Tensor};

    use super::{inference_device, training_device};
    use crate::model::{ModelConfig, SegmentationModel};

    /// The losses of three SGD steps of `model` on `x`, on the device both live on.
    fn losses(mut model: SegmentationModel, x: &Tensor<4>) -> Vec<f32> {
        let mut optim = SgdConfig::new().init();
        (0..3)
            .map(|_| {
                let loss = model.forward(x.clone()).powi_scalar(2).mean();
                let value: f32 = loss.clone().into_scalar();
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = optim.step(0.05, model.clone(), grads);
                value
            })
            .collect()
    }

    /// Where export is built with a GPU backend and a GPU answers: the tiny model trained a
    /// few steps there from the CPU's initial weights and input has the CPU's losses. Built
    /// without one, or with no GPU present, the test says why it skipped.
    #[test]
    fn a_few_gpu_training_steps_follow_the_cpu() {
        if cfg!(not(any(feature = "cuda", feature = "wgpu"))) {
            eprintln!(
                "skipped: export is built without a GPU backend (`--features wgpu` or `cuda`)"
            );
            return;
        }
        let gpu = inference_device();
        let probe = std::panic::catch_unwind(|| Tensor::<1>::from_floats([1.0], &gpu).into_data());
        if probe.is_err() {
            eprintln!("skipped: no GPU answers on {gpu:?}");
            return;
        }
        let cpu = Device::flex().autodiff();
        cpu.seed(7);
        let config = ModelConfig {
            dropout: 0.0,
            ..ModelConfig::tiny()
        };
        let model = SegmentationModel::new(&config, 4, &cpu).unwrap();
        let x = Tensor::<4>::random([2, 5, 16, 64], Distribution::Normal(0.0, 1.0), &cpu);
        let on_cpu = losses(model.clone(), &x);
        let gpu = training_device();
        let on_gpu = losses(model.to_device(&gpu), &x.to_device(&gpu));
        println!("losses on the CPU {on_cpu:?}, on {gpu:?} {on_gpu:?}");
        for (c, g) in on_cpu.iter().zip(&on_gpu) {
            assert!(
                (c - g).abs() <= 1e-3 * c.abs().max(1.0),
                "CPU {c} against GPU {g}"
            );
        }
    }
}
