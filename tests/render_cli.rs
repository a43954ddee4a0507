//! `facesolve render --check-gradients` end to end on the demo rig (needs the canonical mesh that
//! scripts/fetch-assets.sh caches): tangent images against central differences of the
//! antialiased render, the 1e-3 bar, at the default framing and at a turned pose where
//! the face's rim and eye holes move across pixel centres.

mod common;

fn max_relative_error(args: &[&str]) -> f64 {
    let out = common::command()
        .args(["render", "--check-gradients"])
        .args(args)
        .output()
        .expect("run facesolve");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let last = stdout.lines().last().unwrap_or_default();
    last.strip_prefix("max relative error: ")
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no final 'max relative error' line in:\n{stdout}"))
}

#[test]
fn tangents_match_central_differences_at_the_default_framing() {
    let e = max_relative_error(&[]);
    assert!(e < 1e-3, "max relative error {e}");
}

#[test]
fn tangents_match_central_differences_on_a_turned_face() {
    let e = max_relative_error(&[
        "--pose=3.10,0.1,0.05,0.01,0.0,0.6",
        "--weights=jaw_open=0.3",
    ]);
    assert!(e < 1e-3, "max relative error {e}");
}

/// Poses that failed before the edge bands (1.0 at the first: upper-lip triangles fold and swap
/// depth order; 2.6e-3 at the second), and before the blend across interior edges (2.5e-3 and
/// 2.3e-3: kinks of the vertex-interpolated shading where a pixel centre crosses an edge).
#[test]
fn tangents_match_central_differences_at_poses_that_failed_before() {
    for pose in [
        "--pose=3.2,-0.3,0,0,0.01,0.55",
        "--pose=3.1426,0.002,0.001,0.0003,-0.0055,0.621",
    ] {
        let e = max_relative_error(&[pose]);
        assert!(e < 1e-3, "{pose}: max relative error {e}");
    }
}

/// A ten times coarser step straddles many pixel-centre crossings of interior edges: without
/// the blend across them this gave 2.3e-2 (default framing) and 3.2e-3 (yaw 30 degrees).
#[test]
fn tangents_match_central_differences_at_a_coarse_step() {
    for pose in [
        "--pose=3.14159265,0,0,0,-0.0057,0.621",
        "--pose=3.14159265,0.5236,0,0,-0.0057,0.621",
    ] {
        let e = max_relative_error(&[pose, "--step", "1e-6"]);
        assert!(e < 1e-3, "{pose}: max relative error {e}");
    }
}

/// `--worst-pixels N` lists the N pixels contributing most to the pose, jaw and blendshape
/// errors, largest share first, with the triangle and rig part each of the three renders shows.
#[test]
fn worst_pixels_name_the_pixel_triangles_and_parts() {
    let out = common::command()
        .args(["render", "--check-gradients", "--worst-pixels", "4"])
        .output()
        .expect("run facesolve");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let listing: Vec<&str> = stdout
        .lines()
        .skip_while(|l| !l.starts_with("worst pixels"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .collect();
    assert_eq!(listing.len(), 4, "{stdout}");
    let share = |l: &str| -> f64 {
        let s = l
            .split("share ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next());
        s.and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no share in {l}"))
    };
    let shares: Vec<f64> = listing.iter().map(|l| share(l)).collect();
    assert!(shares.windows(2).all(|w| w[0] >= w[1]), "{stdout}");
    assert!(shares.iter().all(|&s| s > 0.0 && s <= 1.0), "{stdout}");
    for l in &listing {
        assert!(l.contains("triangles base "), "{l}");
        let parts_named = ["(face)", "(mouth_interior)", "(teeth)"]
            .iter()
            .map(|p| l.matches(p).count())
            .sum::<usize>()
            + l.matches(" - ").count()
            + l.matches(" -:").count();
        assert_eq!(
            parts_named, 3,
            "each render's triangle or '-' for none: {l}"
        );
    }
}
