//! The compute device training runs on, chosen at build time: burn's CPU backend (`flex`) by
//! default; a GPU backend when export is built with the `cuda` or `wgpu` feature.

use burn::tensor::Device;

/// The device for inference.
pub fn inference_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(all(feature = "wgpu", not(feature = "cuda")))]
    {
        Device::wgpu(burn::tensor::DeviceIndex::Default)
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
