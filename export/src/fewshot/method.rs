//! The few-shot methods compared in the paper (Table I) and its loss ablation (Table III),
//! each a named combination of a cross-entropy, an optional distillation, Lovasz, and which
//! parts train.

use std::fmt;

use burn::tensor::Tensor;

use crate::loss::fewshot::{
    novel_lovasz, plain_cross_entropy, plain_distillation, unbiased_cross_entropy,
    unbiased_distillation,
};
use crate::loss::{LossError, Target, softmax_lovasz};

/// Which cross-entropy a method trains with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CrossEntropy {
    /// Softmax over all channels; base-class points labelled background must be channel 0.
    Plain,
    /// MiB's Eq. 9: background merges background and the base classes.
    Unbiased,
}

/// Which distillation from the frozen base model a method adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distillation {
    /// LwF: the student's old channels against the teacher.
    Plain,
    /// MiB's Eq. 11: the student's background merges background and the novel classes.
    Unbiased,
}

/// Over which channels a method adds Lovasz-softmax.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lovasz {
    /// Background and the novel classes, with the unbiased probabilities (ours).
    Novel,
    /// Every channel, as base training has it: for shots whose every class is labelled.
    All,
}

/// A few-shot method: its losses and what trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Method {
    /// The name `--method` takes.
    pub name: &'static str,
    /// The cross-entropy.
    pub ce: CrossEntropy,
    /// The distillation, if any.
    pub kd: Option<Distillation>,
    /// The Lovasz-softmax term added, if any.
    pub lovasz: Option<Lovasz>,
    /// Whether the backbone stays the base model's (only the heads train): the result can be
    /// served as a head-only bundle on the base backbone.
    pub freeze_backbone: bool,
    /// Whether the base head stays the base model's too (only the novel head trains), as
    /// GFSS keeps its base classifier: with plain CE on few-shot labels, where every base
    /// point is "background", a trained base head unlearns every base class.
    pub freeze_base_head: bool,
}

/// What trains: all, the heads, the novel head only, or the backbone and the novel head.
#[derive(Clone, Copy)]
enum Trains {
    All,
    Heads,
    NovelHead,
    BackboneAndNovelHead,
}

const fn method(
    name: &'static str,
    ce: CrossEntropy,
    kd: Option<Distillation>,
    lovasz: Option<Lovasz>,
    trains: Trains,
) -> Method {
    Method {
        name,
        ce,
        kd,
        lovasz,
        freeze_backbone: matches!(trains, Trains::Heads | Trains::NovelHead),
        freeze_base_head: matches!(trains, Trains::NovelHead | Trains::BackboneAndNovelHead),
    }
}

use CrossEntropy::{Plain as Ce, Unbiased as Uce};
use Distillation::{Plain as Kd, Unbiased as Ukd};

/// Every method, Table I's first, then Table III's loss combinations (without Lovasz, so only
/// the cross-entropy and the distillation vary). GFSS-dyn is GFSS with the backbone made
/// trainable (its base classifier stays frozen). The ablation rows train what the paper's do
/// where it reports them: its plain-CE row is its GFSS row (the novel head only) and its
/// CE + KD row its LwF row (everything); the rows it introduces train everything, as `ours`.
/// Last, `ce-all`, which is no method of the paper: base training's loss (plain CE and
/// Lovasz-softmax over every channel) on every label, everything trained, for adapting to a
/// real street from a scan whose every class is labelled (`--shot-labels all`,
/// `configs/train/real-scan.toml`), where no distillation should hold the model to what it
/// did on the simulator.
pub const METHODS: [Method; 12] = [
    method("ours", Uce, Some(Ukd), Some(Lovasz::Novel), Trains::All),
    method(
        "ours-head",
        Uce,
        Some(Ukd),
        Some(Lovasz::Novel),
        Trains::Heads,
    ),
    method("lwf", Ce, Some(Kd), None, Trains::All),
    method("gfss", Ce, None, None, Trains::NovelHead),
    method("gfss-dyn", Ce, None, None, Trains::BackboneAndNovelHead),
    method("ce", Ce, None, None, Trains::NovelHead),
    method("ce+kd", Ce, Some(Kd), None, Trains::All),
    method("ce+ukd", Ce, Some(Ukd), None, Trains::All),
    method("uce+kd", Uce, Some(Kd), None, Trains::All),
    method("uce", Uce, None, None, Trains::All),
    method("uce+ukd", Uce, Some(Ukd), None, Trains::All),
    method("ce-all", Ce, None, Some(Lovasz::All), Trains::All),
];

/// A name `--method` does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown method `{0}`; known: {known}", known = METHODS.map(|m| m.name).join(", "))]
pub struct UnknownMethod(pub String);

impl Method {
    /// The method called `name`.
    pub fn named(name: &str) -> Result<Self, UnknownMethod> {
        METHODS
            .iter()
            .find(|m| m.name == name)
            .copied()
            .ok_or_else(|| UnknownMethod(name.to_string()))
    }

    /// What the method trains, in words (the tables' configuration column).
    pub fn trains(&self) -> &'static str {
        match (self.freeze_backbone, self.freeze_base_head) {
            (false, false) => "all",
            (true, false) => "heads",
            (true, true) => "novel head",
            (false, true) => "backbone + novel head",
        }
    }

    /// Whether `other` trains exactly as this method does (the same losses and the same
    /// parts), whatever its name: Table III's plain-CE row is GFSS, its CE + KD row LwF, so
    /// one run answers both.
    pub fn trains_as(&self, other: &Method) -> bool {
        Method {
            name: other.name,
            ..*self
        } == *other
    }

    /// This method, then every other method that trains as it does.
    pub fn twins(&self) -> impl Iterator<Item = Method> + '_ {
        std::iter::once(*self).chain(
            METHODS
                .iter()
                .filter(move |m| m.name != self.name && self.trains_as(m))
                .copied(),
        )
    }

    /// Whether the method needs the frozen base model's outputs.
    pub fn needs_teacher(&self) -> bool {
        self.kd.is_some()
    }

    /// The method's loss on fine-tuned `logits` (first `old` channels background + base),
    /// `target` in full channel indices with per-channel cross-entropy `weights`, and the
    /// teacher's probabilities where it distils, the distillation weighted by `kd_weight`.
    pub fn loss(
        &self,
        logits: Tensor<4>,
        target: &Target,
        weights: Option<&Tensor<1>>,
        teacher: Option<Tensor<4>>,
        old: usize,
        kd_weight: f64,
    ) -> Result<Tensor<1>, LossError> {
        let mut loss = match self.ce {
            CrossEntropy::Plain => plain_cross_entropy(logits.clone(), target, weights)?,
            CrossEntropy::Unbiased => unbiased_cross_entropy(logits.clone(), target, old, weights)?,
        };
        match self.lovasz {
            Some(Lovasz::Novel) => loss = loss + novel_lovasz(logits.clone(), target, old)?,
            Some(Lovasz::All) => loss = loss + softmax_lovasz(logits.clone(), target)?,
            None => {}
        }
        if let (Some(kd), Some(teacher)) = (self.kd, teacher) {
            let distilled = match kd {
                Distillation::Plain => plain_distillation(logits, teacher, target, old)?,
                Distillation::Unbiased => unbiased_distillation(logits, teacher, target, old)?,
            };
            loss = loss + distilled.mul_scalar(kd_weight);
        }
        Ok(loss)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_is_found_by_its_name_and_unknown_names_list_them() {
        for m in METHODS {
            assert_eq!(Method::named(m.name).unwrap(), m);
        }
        let err = Method::named("mib").unwrap_err().to_string();
        assert!(
            err.contains("ours-head") && err.contains("gfss-dyn"),
            "{err}"
        );
        let gfss = Method::named("gfss").unwrap();
        assert!(gfss.freeze_backbone && gfss.freeze_base_head);
        let head = Method::named("ours-head").unwrap();
        assert!(head.freeze_backbone && !head.freeze_base_head);
        let dynamic = Method::named("gfss-dyn").unwrap();
        assert!(!dynamic.freeze_backbone && dynamic.freeze_base_head);
        assert_eq!(dynamic.trains(), "backbone + novel head");
        assert_eq!(Method::named("ce").unwrap().trains(), gfss.trains());
        assert_eq!(
            Method::named("ce+kd").unwrap().trains(),
            Method::named("lwf").unwrap().trains()
        );
        assert!(!Method::named("gfss").unwrap().needs_teacher());
    }

    #[test]
    fn the_ablation_rows_that_are_table_one_methods_are_their_twins() {
        let twins = |name: &str| {
            Method::named(name)
                .unwrap()
                .twins()
                .map(|m| m.name)
                .collect::<Vec<_>>()
        };
        assert_eq!(twins("ce"), ["ce", "gfss"]);
        assert_eq!(twins("gfss"), ["gfss", "ce"]);
        assert_eq!(twins("ce+kd"), ["ce+kd", "lwf"]);
        for alone in [
            "ours",
            "ours-head",
            "gfss-dyn",
            "uce",
            "uce+kd",
            "ce+ukd",
            "uce+ukd",
            "ce-all",
        ] {
            assert_eq!(twins(alone), [alone], "{alone}");
        }
    }
}
