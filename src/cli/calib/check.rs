//! `facesolve calib check`: a shoot's calibration against its own footage (src/calibcheck).

use std::io::Write;

use super::*;
use anyhow::{Context, bail};

/// Triangulates the shoot's landmarks, finds moved cameras and writes DIR's report.
pub(super) fn check(a: CheckArgs) -> anyhow::Result<()> {
    use facesolve::calibcheck::{
        CheckRequest,
        analysis::{CheckSettings, Debias},
        output::verdict,
    };
    let mut settings = CheckSettings::default();
    if let Some(v) = a.step_deg {
        if !(v > 0.0 && v.is_finite()) {
            bail!("--step-deg must be positive, not {v}");
        }
        settings.thresholds.step_deg = v;
        settings.thresholds.pair_step_deg = v;
    }
    if let Some(v) = a.score {
        if !(v > 0.0 && v.is_finite()) {
            bail!("--score must be positive, not {v}");
        }
        settings.thresholds.score = v;
        settings.thresholds.pair_score = v;
    }
    if let Some(v) = a.translation_prior_mm {
        if !(v >= 0.0 && v.is_finite()) {
            bail!("--translation-prior-mm must be 0 or positive, not {v}");
        }
        settings.translation_prior_mm = v;
    }
    if let Some(v) = a.translation_bound_mm {
        if v.is_nan() || v < 0.0 {
            bail!("--translation-bound-mm must be 0 or positive, not {v}");
        }
        settings.translation_bound_mm = v;
    }
    if let Some(v) = a.roll_prior_deg {
        if v.is_nan() || v < 0.0 {
            bail!("--roll-prior-deg must be 0 or positive, not {v}");
        }
        settings.roll_prior_deg = v;
    }
    settings.differential = a.differential;
    settings.debias = match a.debias {
        DebiasArg::None => Debias::None,
        DebiasArg::HeldOut => Debias::HeldOut,
        DebiasArg::Joint => Debias::Joint,
    };
    let request = CheckRequest {
        shoot: a.shoot.clone(),
        out: a.out.clone(),
        observations: a.observations,
        cameras: a.cameras,
        frames: a.frames,
        settings,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let o = facesolve::calibcheck::run(&request)
        .with_context(|| format!("checking the calibration of {}", a.shoot.display()))?;
    for c in &o.result.cameras {
        let corr = c.correction.as_ref().map_or(String::new(), |k| {
            format!(
                ", correction {:.3} deg {:.2} mm",
                k.rotation_deg, k.translation_mm
            )
        });
        say!(
            "{:8} {:10} residual median {:.2} px, p95 {:.2} px{corr}",
            c.name,
            match c.moved_at_frame {
                Some(f) if c.moved => format!("moved@{f}"),
                _ => "consistent".into(),
            },
            c.reprojection_px.median,
            c.reprojection_px.p95
        );
    }
    for p in &o.result.pairs {
        say!(
            "pair {}-{}: {} (epipolar median {:.2} px)",
            p.cameras[0],
            p.cameras[1],
            if p.consistent {
                "consistent"
            } else {
                "inconsistent"
            },
            p.epipolar_median_px
        );
    }
    say!("{}", verdict(&o.result));
    say!(
        "observations {:.1} s ({} of {} plates cached), check {:.1} s",
        o.seconds_observing,
        o.cached,
        o.result.frames.len() * o.result.cameras.len(),
        o.seconds_checking
    );
    for p in &o.corrected {
        say!("wrote        {}", p.display());
    }
    say!("wrote        {}", a.out.join("check.json").display());
    Ok(())
}
