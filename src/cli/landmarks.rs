//! `facesolve landmarks IMAGE... --out lm.json [--overlay OUT.png] [--check-jvp]`: face detection
//! and landmarks in plate pixels.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use serde::Serialize;

use facesolve::networks::crop::{CropOptions, FaceCrop, FloatImage};
use facesolve::networks::detector::{Detection, FaceDetector};
use facesolve::networks::landmarks::{
    FaceMeshLandmarks, HeatmapConfig, HeatmapLandmarks, LandmarkNetwork, crop_for,
    landmarks_in_plate,
};
use facesolve::networks::{JvpCheck, ModelStore, Network, check_jvp, ndarray};

#[derive(Args)]
pub struct LandmarksArgs {
    /// Images (plates) to run on.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Output JSON: {"images":[{"path", "faces":[{"score", "box", "landmarks":[[x,y,z],...]}]}]}.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the boxes and landmarks on the image (with several images: OUT stem + index).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Check the landmark network's JVP against f64 central differences on each face crop.
    #[arg(long)]
    pub check_jvp: bool,
    /// A heatmap landmark model (3D-FAN style ONNX, NCHW RGB input, [1,K,H,W] heatmaps) instead of FaceMesh.
    #[arg(long)]
    pub heatmap_model: Option<PathBuf>,
    /// Soft-argmax sharpness for --heatmap-model (Bao et al. Eq. 3).
    #[arg(long, default_value_t = 50.0)]
    pub heatmap_beta: f64,
    /// Crop side relative to the detection box's longer side.
    #[arg(long, default_value_t = 1.5)]
    pub margin: f64,
    /// Do not roll the crop to the eye line.
    #[arg(long)]
    pub no_roll: bool,
}

#[derive(Serialize)]
struct FaceOut {
    score: f32,
    #[serde(rename = "box")]
    bbox: [f32; 4],
    landmarks: Vec<[f64; 3]>,
}

#[derive(Serialize)]
struct ImageOut {
    path: String,
    faces: Vec<FaceOut>,
}

#[derive(Serialize)]
struct LandmarksFile {
    images: Vec<ImageOut>,
}

enum Landmarker {
    Mesh(FaceMeshLandmarks<Network>),
    Heatmap(HeatmapLandmarks<Network>),
}

impl Landmarker {
    fn net(&self) -> &dyn LandmarkNetwork {
        match self {
            Landmarker::Mesh(m) => m,
            Landmarker::Heatmap(h) => h,
        }
    }
    /// The network's JVP on this crop against f64 central differences (netcore's checker).
    fn check_jvp(&self, crop: &FloatImage) -> anyhow::Result<JvpCheck> {
        let (net, x) = match self {
            Landmarker::Mesh(m) => (&m.engine, m.input_tensor(crop)),
            Landmarker::Heatmap(h) => (&h.engine, h.input_tensor(crop)),
        };
        let x = ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(&x.shape), x.data)?;
        Ok(check_jvp(net, x.view())?)
    }
}

pub fn run(args: LandmarksArgs) -> anyhow::Result<()> {
    let store = ModelStore::open_default()?;
    let detector = FaceDetector::load(&store)?;
    let landmarker = match &args.heatmap_model {
        Some(p) => {
            let mut cfg = HeatmapConfig::new(p);
            cfg.beta = args.heatmap_beta;
            Landmarker::Heatmap(HeatmapLandmarks::load(&store, cfg)?)
        }
        None => Landmarker::Mesh(FaceMeshLandmarks::load(&store)?),
    };
    let net = landmarker.net();
    let opts = CropOptions {
        margin: args.margin,
        roll_from_eyes: !args.no_roll,
    };
    let bar = facesolve::progress::bar(args.images.len() as u64, "landmarks");
    let mut out = LandmarksFile { images: Vec::new() };
    let mut worst: Option<f64> = None;
    for (n, path) in args.images.iter().enumerate() {
        let rgb = image::open(path)
            .with_context(|| format!("cannot read image {}", path.display()))?
            .to_rgb8();
        let plate = FloatImage::from_rgb8(&rgb);
        let dets = detector
            .detect(&plate)
            .with_context(|| format!("face detection on {}", path.display()))?;
        tracing::info!("{}: {} face(s)", path.display(), dets.len());
        let mut faces = Vec::new();
        let mut drawn = Vec::new();
        for (i, det) in dets.iter().enumerate() {
            let crop = FaceCrop::from_detection(det, &opts);
            let lm = landmarks_in_plate(net, &plate, &crop)
                .with_context(|| format!("{} on {}", net.name(), path.display()))?;
            if args.check_jvp {
                let c = crop_for(net, &plate, &crop)?;
                let check = bar.suspend(|| landmarker.check_jvp(&c))?;
                println!("{} face {i}:\n{check}", path.display());
                worst = Some(worst.unwrap_or(0.0).max(check.max_rel_error));
            }
            let z = lm.z.clone().unwrap_or_else(|| vec![0.0; lm.points.len()]);
            faces.push(FaceOut {
                score: det.score,
                bbox: [det.bbox.x0, det.bbox.y0, det.bbox.x1, det.bbox.y1],
                landmarks: lm
                    .points
                    .iter()
                    .zip(&z)
                    .map(|(p, z)| [p[0], p[1], *z])
                    .collect(),
            });
            drawn.push((det.clone(), crop, lm.points));
        }
        if let Some(o) = &args.overlay {
            let target = overlay_path(o, n, args.images.len());
            draw_overlay(rgb, &drawn)
                .save(&target)
                .with_context(|| format!("cannot write overlay {}", target.display()))?;
        }
        out.images.push(ImageOut {
            path: path.display().to_string(),
            faces,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let text = serde_json::to_string_pretty(&out)?;
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let nfaces: usize = out.images.iter().map(|i| i.faces.len()).sum();
    eprintln!(
        "{}: {} image(s), {} face(s)",
        args.out.display(),
        out.images.len(),
        nfaces
    );
    if let Some(w) = worst {
        println!("max relative error: {w:.3e}");
    } else if args.check_jvp {
        anyhow::bail!("--check-jvp: no face found, nothing checked");
    }
    Ok(())
}

fn overlay_path(o: &Path, n: usize, total: usize) -> PathBuf {
    if total == 1 {
        return o.to_owned();
    }
    let stem = o
        .file_stem()
        .map_or("overlay".into(), |s| s.to_string_lossy().into_owned());
    let ext = o
        .extension()
        .map_or("png".into(), |s| s.to_string_lossy().into_owned());
    o.with_file_name(format!("{stem}-{n:04}.{ext}"))
}

fn put(img: &mut image::RgbImage, x: f64, y: f64, c: [u8; 3]) {
    let (xi, yi) = (x.round(), y.round());
    if xi >= 0.0 && yi >= 0.0 && (xi as u32) < img.width() && (yi as u32) < img.height() {
        img.put_pixel(xi as u32, yi as u32, image::Rgb(c));
    }
}

fn line(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        put(img, a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), c);
    }
}

/// Boxes in green, the rolled crop square in blue, landmarks as red 3x3 dots.
fn draw_overlay(
    mut img: image::RgbImage,
    faces: &[(Detection, FaceCrop, Vec<[f64; 2]>)],
) -> image::RgbImage {
    for (det, crop, pts) in faces {
        let b = det.bbox;
        let corners = [
            [b.x0 as f64, b.y0 as f64],
            [b.x1 as f64, b.y0 as f64],
            [b.x1 as f64, b.y1 as f64],
            [b.x0 as f64, b.y1 as f64],
        ];
        let m = crop.crop_to_plate(1);
        let sq = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]].map(|p| m.apply(p));
        for k in 0..4 {
            line(&mut img, corners[k], corners[(k + 1) % 4], [0, 255, 0]);
            line(&mut img, sq[k], sq[(k + 1) % 4], [0, 128, 255]);
        }
        for p in pts {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    put(&mut img, p[0] + dx as f64, p[1] + dy as f64, [255, 0, 0]);
                }
            }
        }
    }
    img
}
