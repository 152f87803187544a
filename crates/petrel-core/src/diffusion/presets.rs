//! The presets of the diffusion planners: the rows of the paper's Table I
//! (DESIGN §2), each a `DiffusionSettings` of the one pipeline.

use super::settings::{DiffusionSettings, Guidance, ProjectionMode, Sampler, Selection};
use crate::global_guide::{GlobalGuideSettings, GuideKind};
use crate::projection::ProjectionSettings;

/// The tightening `delta` of the `*-tight` presets (m).
pub const TIGHTENING: f64 = 0.1;

/// The diffusion presets (DESIGN §2).
pub const DIFFUSION_PLANNERS: &[&str] = &[
    "petrel",
    "dsafempc",
    "dpcc-r",
    "dpcc-c",
    "dpcc-t",
    "cobl",
    "diffuser",
    "guidance",
    "model-free",
    "post-proc",
    "dpcc-r-tight",
    "dpcc-c-tight",
    "dpcc-t-tight",
    "guidance-tight",
    "model-free-tight",
    "post-proc-tight",
];

/// The settings of a preset, or None for an unknown name.
pub fn preset(name: &str) -> Option<DiffusionSettings> {
    let (base, tight) = match name.strip_suffix("-tight") {
        Some(b) => (b, true),
        None => (name, false),
    };
    let d = DiffusionSettings::default();
    // The baselines run SCP to convergence at every projection, as DPCC's
    // code does; D-SafeMPC stops its intermediate ones at the first
    // feasible iterate (`intermediate_convergence_tolerance`).
    let no_guidance = DiffusionSettings {
        guidance: Guidance::None,
        selection: Selection::First,
        project_clean_estimate: false,
        intermediate_convergence_tolerance: None,
        ..d.clone()
    };
    let mut s = match base {
        // The product planner: D-SafeMPC with the global guide (DESIGN §1).
        "petrel" => DiffusionSettings {
            guide: GlobalGuideSettings {
                kind: GuideKind::Geodesic,
                ..GlobalGuideSettings::default()
            },
            ..d
        },
        "dsafempc" => d,
        "dpcc-r" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            ..no_guidance
        },
        "dpcc-c" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            selection: Selection::LeastProjection,
            ..no_guidance
        },
        "dpcc-t" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            selection: Selection::ClosestToPrevious,
            ..no_guidance
        },
        "cobl" => DiffusionSettings {
            guidance: Guidance::Cobl,
            sampler: Sampler::Ddim,
            projection_mode: ProjectionMode::None,
            selection: Selection::First,
            ..d
        },
        "diffuser" => DiffusionSettings {
            projection_mode: ProjectionMode::None,
            ..no_guidance
        },
        "guidance" => DiffusionSettings {
            guidance: Guidance::CostGradient,
            projection_mode: ProjectionMode::None,
            ..no_guidance
        },
        "model-free" => DiffusionSettings {
            projection_mode: ProjectionMode::Threshold,
            projection: ProjectionSettings {
                with_dynamics: false,
                ..ProjectionSettings::default()
            },
            ..no_guidance
        },
        "post-proc" => DiffusionSettings {
            projection_mode: ProjectionMode::PostProcess,
            ..no_guidance
        },
        _ => return None,
    };
    if tight {
        if !matches!(
            base,
            "dpcc-r" | "dpcc-c" | "dpcc-t" | "guidance" | "model-free" | "post-proc"
        ) {
            return None;
        }
        s.margins.tightening = TIGHTENING;
    }
    Some(s)
}
