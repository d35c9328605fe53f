//! The writer's graphs, run by tract, against the reference ops.

use tract_onnx::prelude::*;

use super::graph::{ConvSpec, DepthToSpaceMode, GraphBuilder, Weights, encode};
use super::reference::{self, T4};

/// Deterministic pseudo-random values in [-1, 1).
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn w(shape: &[usize], seed: u64) -> Weights {
    Weights {
        data: values(shape.iter().product(), seed),
        shape: shape.to_vec(),
    }
}

fn run_tract(bytes: &[u8], input: &T4) -> T4 {
    let model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let x = Tensor::from_shape(&input.1, &input.0).unwrap();
    let out = model.run(tvec!(x.into())).unwrap();
    let t = out[0].to_plain_array_view::<f32>().unwrap();
    let s = t.shape();
    (t.iter().copied().collect(), [s[0], s[1], s[2], s[3]])
}

fn max_abs_diff(a: &T4, b: &T4) -> f32 {
    assert_eq!(a.1, b.1, "shapes differ");
    a.0.iter()
        .zip(&b.0)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn every_op_matches_the_reference() {
    let shape = [2, 3, 8, 12];
    let x: T4 = (values(shape.iter().product(), 1), shape);
    let mut g = GraphBuilder::new("ops");
    let input = g.input("input", &shape);
    // conv 3x3 dilation 2 pad 2 with bias -> 8 channels
    let (cw, cb) = (w(&[8, 3, 3, 3], 2), w(&[8], 3));
    let spec = ConvSpec {
        stride: [1, 1],
        pads: [2, 2, 2, 2],
        dilation: [2, 2],
    };
    let c1 = g.conv("c1", &input, &cw, Some(&cb), spec);
    // 2x2 dilation 2 pad 1 keeps the size (SalsaNext's third conv)
    let cw2 = w(&[8, 8, 2, 2], 4);
    let spec2 = ConvSpec {
        stride: [1, 1],
        pads: [1, 1, 1, 1],
        dilation: [2, 2],
    };
    let c2 = g.conv("c2", &c1, &cw2, None, spec2);
    let bn: Vec<Weights> = (0..4).map(|i| w(&[8], 10 + i)).collect();
    let var = Weights {
        data: bn[3].data.iter().map(|v| v.abs() + 0.1).collect(),
        shape: vec![8],
    };
    let b = g.batch_norm("bn", &c2, [&bn[0], &bn[1], &bn[2], &var], 1e-5);
    let l = g.leaky_relu("act", &b, 0.01);
    let p = g.avg_pool("pool", &l, [3, 3], [2, 2], [1, 1], true);
    let d = g.depth_to_space("up", &p, 2, DepthToSpaceMode::Crd);
    // The strided stem on the input, upsampled back by a nearest Resize. (A strided
    // conv right after DepthToSpace makes tract 0.23's optimiser fail with "Invalid axis"
    // while pulling the stride over the reshape: the networks must not do that.)
    let sw = w(&[4, 3, 1, 2], 5);
    let stem = g.conv(
        "stem",
        &input,
        &sw,
        None,
        ConvSpec {
            stride: [1, 2],
            pads: [0, 0, 0, 0],
            dilation: [1, 1],
        },
    );
    let up = g.resize_nearest("tail", &stem, [1, 1, 1, 2]);
    let cat = g.concat("cat", &[&d, &up], 1);
    let sum = g.add("sum", &cat, &cat);
    g.output(&sum, "out", &[2, 6, 8, 12]);
    let bytes = encode(&g.finish("test"));
    let got = run_tract(&bytes, &x);

    let r1 = reference::conv(
        &x,
        &cw.data,
        [8, 3, 3, 3],
        Some(&cb.data),
        [1, 1],
        [2, 2, 2, 2],
        [2, 2],
    );
    let r2 = reference::conv(
        &r1,
        &cw2.data,
        [8, 8, 2, 2],
        None,
        [1, 1],
        [1, 1, 1, 1],
        [2, 2],
    );
    let rb = reference::batch_norm(&r2, &bn[0].data, &bn[1].data, &bn[2].data, &var.data, 1e-5);
    let rl = reference::leaky_relu(&rb, 0.01);
    let rp = reference::avg_pool_include_pad(&rl, 3, 2, 1);
    let rd = reference::pixel_shuffle(&rp, 2);
    let rs = reference::conv(
        &x,
        &sw.data,
        [4, 3, 1, 2],
        None,
        [1, 2],
        [0, 0, 0, 0],
        [1, 1],
    );
    let ru = reference::upsample_nearest(&rs, 1, 2);
    let rc = reference::concat_channels(&[&rd, &ru]);
    let want = reference::add(&rc, &rc);
    let diff = max_abs_diff(&got, &want);
    assert!(diff < 1e-4, "max |diff| {diff}");
}

mod parity {
    use burn::module::Module;
    use burn::tensor::{Device, Distribution, Tensor};

    use crate::model::{Head, ModelConfig, SegmentationModel};
    use crate::onnx::graph::encode;
    use crate::onnx::model::{TailLayout, backbone_graph, head_graph};

    pub(super) fn tiny() -> ModelConfig {
        ModelConfig {
            context_blocks: 2,
            ..ModelConfig::tiny()
        }
    }

    /// A model whose BatchNorm running statistics have moved away from (0, 1), as after
    /// training: a few training-mode forwards on an autodiff device.
    pub(super) fn trained_like(config: &ModelConfig, heads: &[usize]) -> SegmentationModel {
        let d = Device::flex().autodiff();
        d.seed(11);
        let mut model = SegmentationModel::new(config, heads[0], &d).unwrap();
        for &k in &heads[1..] {
            model
                .push_head(Head::new(config.feature_channels(), k, &d).unwrap())
                .unwrap();
        }
        for _ in 0..3 {
            let x = Tensor::<4>::random([2, 5, 16, 64], Distribution::Normal(0.5, 2.0), &d);
            let _ = model.forward(x);
        }
        model.valid()
    }

    fn check(heads: &[usize], layout: TailLayout) {
        let model = trained_like(&tiny(), heads);
        let d = Device::flex();
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Normal(0.0, 1.5), &d);
        let want_features: Vec<f32> = model.backbone_forward(x.clone()).try_into_vec_as().unwrap();
        let want_logits: Vec<f32> = model.forward(x.clone()).try_into_vec_as().unwrap();
        let host: Vec<f32> = x.try_into_vec_as().unwrap();
        let backbone = encode(&backbone_graph(&model.backbone, 16, 64, layout).unwrap());
        let head = encode(&head_graph(&model.heads, 16, 64).unwrap());
        let features = super::run_tract(&backbone, &(host, [1, 5, 16, 64]));
        let logits = super::run_tract(&head, &features);
        assert_eq!(logits.1, [1, heads.iter().sum::<usize>(), 16, 64]);
        let (got_f, got_l) = (features.0, logits.0);
        let rel = |got: &[f32], want: &[f32]| {
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
            let diff = got
                .iter()
                .zip(want)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            (diff, diff / scale)
        };
        let (df, rf) = rel(&got_f, &want_features);
        let (dl, rl) = rel(&got_l, &want_logits);
        println!(
            "heads {heads:?}, {layout:?} tail: features max |diff| {df:.3e} (rel {rf:.2e}), logits max |diff| {dl:.3e} (rel {rl:.2e})"
        );
        assert!(rf < 1e-4 && rl < 1e-4, "features rel {rf}, logits rel {rl}");
    }

    #[test]
    fn tract_runs_the_exported_base_model_as_burn_does() {
        check(&[16], TailLayout::Split);
        check(&[16], TailLayout::Joined);
    }

    #[test]
    fn tract_runs_the_exported_adapted_model_as_burn_does() {
        check(&[16, 4], TailLayout::Split);
    }
}

mod read_back {
    use burn::tensor::{Device, Distribution, Tensor};

    use prost::Message;

    use super::parity::{tiny, trained_like};
    use crate::onnx::graph::encode;
    use crate::onnx::model::{TAIL_INPUT, TAIL_LAYER, TailLayout, backbone_graph, head_graph};
    use crate::onnx::read::{GraphLayers, ReadError, read_model};

    fn graphs(
        heads: &[usize],
        layout: TailLayout,
    ) -> (crate::model::SegmentationModel, Vec<u8>, Vec<u8>) {
        let model = trained_like(&tiny(), heads);
        let backbone = encode(&backbone_graph(&model.backbone, 16, 64, layout).unwrap());
        let head = encode(&head_graph(&model.heads, 16, 64).unwrap());
        (model, backbone, head)
    }

    /// A model read back from its graphs, in either tail layout, has its config and computes
    /// exactly what it computed, and writes the same bytes again in the layout it was read in
    /// (so a head trained on it names the same backbone).
    #[test]
    fn a_written_model_reads_back_exactly() {
        let cases = [
            (vec![16], TailLayout::Split),
            (vec![16, 4], TailLayout::Split),
            (vec![16], TailLayout::Joined),
        ];
        for (heads, layout) in cases {
            let (model, backbone, head) = graphs(&heads, layout);
            let d = Device::flex();
            let layers = GraphLayers::decode("backbone.onnx", &backbone).unwrap();
            assert_eq!(layers.tail_layout(), layout);
            let (read, config) = read_model(
                &layers,
                &GraphLayers::decode("head.onnx", &head).unwrap(),
                &heads,
                tiny().dropout,
                &d,
            )
            .unwrap();
            assert_eq!(config, tiny());
            let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Normal(0.0, 1.5), &d);
            let diff: f32 = (read.forward(x.clone()) - model.forward(x))
                .abs()
                .max()
                .into_scalar();
            assert_eq!(diff, 0.0, "heads {heads:?}, {layout:?}");
            assert_eq!(
                encode(&backbone_graph(&read.backbone, 16, 64, layout).unwrap()),
                backbone
            );
            assert_eq!(encode(&head_graph(&read.heads, 16, 64).unwrap()), head);
        }
    }

    fn refused<T>(result: Result<T, ReadError>) -> ReadError {
        match result {
            Ok(_) => panic!("read a graph that is not the network"),
            Err(e) => e,
        }
    }

    #[test]
    fn graphs_that_are_not_the_network_are_refused_naming_the_layer() {
        let (_, backbone, head) = graphs(&[16], TailLayout::CURRENT);
        let d = Device::flex();
        let backbone_layers = GraphLayers::decode("backbone.onnx", &backbone).unwrap();
        let head_layers = GraphLayers::decode("head.onnx", &head).unwrap();

        let err = refused(read_model(
            &backbone_layers,
            &head_layers,
            &[12, 5],
            0.2,
            &d,
        ));
        assert!(
            matches!(err, ReadError::Tensor { ref layer, .. } if layer == "head"),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("head.onnx") && msg.contains("[17, 6, 1, 1]"),
            "{msg}"
        );

        // The head graph offered as the backbone: no stem.
        let err = refused(read_model(&head_layers, &head_layers, &[16], 0.2, &d));
        assert!(
            matches!(err, ReadError::MissingLayer { ref layer, .. } if layer == "context0.shortcut"),
            "{err}"
        );

        // A truncated file.
        let err = refused(GraphLayers::decode(
            "backbone.onnx",
            &backbone[..backbone.len() / 2],
        ));
        assert!(matches!(err, ReadError::Decode { .. }), "{err}");

        // A split tail with its input half taken out.
        let mut model = tract_onnx::pb::ModelProto::decode(&backbone[..]).unwrap();
        let graph = model.graph.as_mut().unwrap();
        graph.node.retain(|n| !n.name.starts_with(TAIL_INPUT));
        let err = refused(GraphLayers::decode("backbone.onnx", &encode(&model)));
        assert!(
            matches!(err, ReadError::Tensor { ref layer, .. } if layer == TAIL_LAYER),
            "{err}"
        );
        assert!(err.to_string().contains(TAIL_INPUT), "{err}");
    }
}
