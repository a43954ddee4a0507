//! The HTML reports opened in a real browser (issue 16): Debian's `chromium`, headless, with
//! the network off (its own network namespace when `unshare` can make one, and a dead proxy
//! either way), on `facesolve report` of a synthetic shoot and on `facesolve calib report` of the
//! example rig and of that shoot. Checks: no console message, no CSP violation, no request
//! from the page (Chromium's net log and the page's resource timing), every plot and picture
//! laid out with a non-zero size and every picture decoded, the numbers shown equal
//! report.json's, and the page under 5 MB. `scripts/install-system-deps.sh` installs chromium;
//! `facesolve synth` needs `facesolve-synth` built beside `facesolve` (`cargo test --workspace`
//! builds it; alone: `cargo build -p facesolve-synthetic`).

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{Value, json};

use common::{facesolve, ok};

const RIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/cameras/examples/stereo-witness"
);
const MAX_PAGE_BYTES: u64 = 5_000_000;

fn chromium() -> PathBuf {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("chromium"))
            .find(|p| p.is_file())
    });
    found.unwrap_or_else(|| {
        panic!("chromium is not installed: run scripts/install-system-deps.sh (Debian's chromium)")
    })
}

/// `unshare -n` (root) or `unshare -rn` (user namespaces): a prefix that runs the browser with
/// no network interface but loopback; empty if neither works here (the dead proxy remains).
fn no_network_prefix() -> Vec<&'static str> {
    for prefix in [vec!["unshare", "-n"], vec!["unshare", "-rn"]] {
        let works = Command::new(prefix[0])
            .args(&prefix[1..])
            .arg("true")
            .status()
            .is_ok_and(|s| s.success());
        if works {
            return prefix;
        }
    }
    eprintln!("unshare cannot make a network namespace here; relying on the dead proxy");
    Vec::new()
}

/// Records, in the DOM, what the page did: errors (script, resource, CSP), console output,
/// the layout size of every plot and picture, and every resource fetched. Inserted first in
/// `<head>`, ahead of the page's Content-Security-Policy, which applies to what follows it.
const HARNESS: &str = r#"<script>
(function () {
  var log = [];
  window.addEventListener('error', function (e) {
    var t = e.target || {};
    log.push('error: ' + (e.message || t.src || t.href || (t.getAttribute && t.getAttribute('href')) || t.tagName));
  }, true);
  document.addEventListener('securitypolicyviolation', function (e) {
    log.push('csp: ' + e.violatedDirective + ' ' + e.blockedURI);
  });
  ['error', 'warn', 'log', 'info'].forEach(function (k) {
    var f = console[k];
    console[k] = function () { log.push('console.' + k + ': ' + Array.prototype.join.call(arguments, ' ')); f.apply(console, arguments); };
  });
  window.addEventListener('load', function () {
    var items = [];
    document.querySelectorAll('svg.plot, img, svg.plot image').forEach(function (el) {
      var r = el.getBoundingClientRect();
      items.push({ tag: el.tagName.toLowerCase(), w: r.width, h: r.height,
                   natural: el.tagName.toLowerCase() === 'img' ? el.naturalWidth : -1,
                   complete: el.tagName.toLowerCase() === 'img' ? el.complete : true });
    });
    var res = performance.getEntriesByType('resource').map(function (x) { return x.name; });
    var pre = document.createElement('pre');
    pre.id = 'facesolve-harness';
    pre.textContent = JSON.stringify({ log: log, items: items, resources: res });
    document.body.appendChild(pre);
  });
})();
</script>
"#;

struct Loaded {
    /// The DOM after load, as Chromium serialises it.
    dom: String,
    harness: Value,
}

/// Requests the page itself made, from Chromium's net log (its own background requests carry
/// no page origin in their isolation key; a page opened from a file has `file://`).
fn page_requests(netlog: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(netlog).expect("chromium wrote its net log");
    // An interrupted log lacks its closing brackets; what matters are the events already in it.
    let v: Value = serde_json::from_str(&text)
        .or_else(|_| serde_json::from_str(&format!("{}]}}", text.trim_end().trim_end_matches(','))))
        .expect("the net log is JSON");
    let types: HashMap<i64, String> = v["constants"]["logEventTypes"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, n)| (n.as_i64().unwrap(), k.clone()))
        .collect();
    v["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| {
            e["type"]
                .as_i64()
                .and_then(|t| types.get(&t))
                .is_some_and(|t| t == "URL_REQUEST_START_JOB")
        })
        .filter(|e| {
            e["params"]["network_isolation_key"]
                .as_str()
                .is_some_and(|k| k.contains("file://"))
        })
        .map(|e| e["params"]["url"].as_str().unwrap_or("?").to_string())
        .collect()
}

fn browser_args(profile: &Path) -> Vec<String> {
    [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--proxy-server=http://127.0.0.1:9",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("--user-data-dir={}", profile.display())])
    .collect()
}

/// Opens `page` (a copy with the harness) and returns the DOM after load; asserts the page made
/// no request, logged nothing and drew everything.
fn open_in_browser(page: &Path) -> Loaded {
    let work = tempfile::tempdir().unwrap();
    let html = std::fs::read_to_string(page).unwrap();
    let at = html.find("<head>").expect("a <head>") + "<head>".len();
    let copy = work.path().join("page.html");
    std::fs::write(&copy, format!("{}\n{HARNESS}{}", &html[..at], &html[at..])).unwrap();
    let netlog = work.path().join("netlog.json");
    let prefix = no_network_prefix();
    let browser = chromium();
    let mut cmd = Command::new(prefix.first().map_or(browser.as_os_str(), |p| p.as_ref()));
    if !prefix.is_empty() {
        cmd.args(&prefix[1..]).arg(&browser);
    }
    let out = cmd
        .args(browser_args(&work.path().join("profile")))
        .args([
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=10000",
            "--window-size=1400,1000",
        ])
        .arg(format!("--log-net-log={}", netlog.display()))
        .arg("--dump-dom")
        .arg(format!("file://{}", copy.display()))
        .output()
        .expect("run chromium");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium failed: {stderr}");
    // Every console message of the page reaches stderr as ":CONSOLE"; the page has no script,
    // so any is an error (a CSP violation, a broken image). Chromium's own pages (`chrome://`
    // sources, e.g. its "slow network" notice on a loaded machine) are not the page's.
    let console: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE") && !l.contains("source: chrome://"))
        .collect();
    assert!(
        console.is_empty(),
        "{}: console output: {console:#?}",
        page.display()
    );
    let requests = page_requests(&netlog);
    assert!(
        requests.is_empty(),
        "{}: network requests: {requests:?}",
        page.display()
    );

    let dom = String::from_utf8_lossy(&out.stdout).into_owned();
    let start = dom
        .find("<pre id=\"facesolve-harness\">")
        .unwrap_or_else(|| {
            panic!(
                "the harness did not run; DOM: {}",
                &dom[..dom.len().min(400)]
            )
        });
    let text = &dom[start + "<pre id=\"facesolve-harness\">".len()..];
    let text = &text[..text.find("</pre>").unwrap()];
    let harness: Value = serde_json::from_str(&unescape(text)).unwrap();
    assert_eq!(harness["log"], json!([]), "{}: page errors", page.display());
    let resources: Vec<&str> = harness["resources"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r.as_str())
        .filter(|r| !r.starts_with("data:"))
        .collect();
    assert!(resources.is_empty(), "fetched: {resources:?}");
    let items = harness["items"].as_array().unwrap();
    assert!(!items.is_empty());
    for it in items {
        assert!(
            it["w"].as_f64().unwrap() > 1.0 && it["h"].as_f64().unwrap() > 1.0,
            "{}: not laid out: {it}",
            page.display()
        );
        assert_eq!(it["complete"], true, "{it}");
        if it["tag"] == "img" {
            assert!(it["natural"].as_f64().unwrap() > 0.0, "not decoded: {it}");
        }
    }
    Loaded { dom, harness }
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&#39;", "'")
        .replace("&amp;", "&")
}

/// Every `data-key="K">V<` cell of a page: key to shown text.
fn cells(dom: &str) -> HashMap<String, String> {
    let mut out = HashMap::new();
    let mut rest = dom;
    while let Some(i) = rest.find("data-key=\"") {
        rest = &rest[i + "data-key=\"".len()..];
        let key = &rest[..rest.find('"').unwrap()];
        let gt = rest.find('>').unwrap();
        let value = &rest[gt + 1..gt + 1 + rest[gt + 1..].find('<').unwrap()];
        out.insert(unescape(key), unescape(value));
    }
    out
}

fn element_text(dom: &str, id: &str) -> String {
    let tag = format!("id=\"{id}\">");
    let start = dom.find(&tag).unwrap_or_else(|| panic!("no #{id}")) + tag.len();
    unescape(&dom[start..start + dom[start..].find('<').unwrap()])
}

fn shown(v: &Value, decimals: usize) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.decimals$}"),
        None => "-".into(),
    }
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A small synthetic shoot (6 frames, 160x120, per-vertex albedo: no networks).
fn synthetic_shoot(dir: &Path) -> PathBuf {
    let synth = Path::new(env!("CARGO_BIN_EXE_facesolve")).with_file_name("facesolve-synth");
    assert!(
        synth.is_file(),
        "{} is missing: cargo test --workspace builds it (alone: cargo build -p facesolve-synthetic)",
        synth.display()
    );
    let out = dir.join("shoot");
    ok(&[
        "synth",
        "--preset",
        "stereo-witness",
        "--frames",
        "6",
        "--seed",
        "3",
        "--size",
        "160x120",
        "--shutter-samples",
        "1",
        "--vertex-albedo",
        "--out",
        out.to_str().unwrap(),
    ]);
    out.join("shoot.toml")
}

/// A "solved" run: the truth with a known perturbation (0.4 deg about the camera's y axis
/// and 2 mm along x for the head, the jaw 1 deg more open, every weight +0.02), frame 3
/// recorded as failed, and overlays of cam0 and cam1 made from the sRGB plates.
fn solved_run(shoot: &Path, run: &Path) -> PathBuf {
    let truth = read_json(&shoot.join("matchmove.json"));
    let mut solved = truth.clone();
    for f in solved["frames"].as_array_mut().unwrap() {
        let r = f["rotation_xyz_rad"].as_array().unwrap();
        let rot = nalgebra::Rotation3::from_euler_angles(
            r[0].as_f64().unwrap(),
            r[1].as_f64().unwrap(),
            r[2].as_f64().unwrap(),
        );
        let turned =
            nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::y() * 0.4f64.to_radians())
                * rot;
        let (x, y, z) = turned.euler_angles();
        f["rotation_xyz_rad"] = json!([x, y, z]);
        f["translation_m"][0] = json!(f["translation_m"][0].as_f64().unwrap() + 0.002);
        if f["jaw"].is_object() {
            let jx = f["jaw"]["rotation_xyz_rad"][0].as_f64().unwrap();
            f["jaw"]["rotation_xyz_rad"][0] = json!(jx + 1f64.to_radians());
        }
        if let Some(ws) = f["weights"].as_array_mut() {
            for w in ws {
                w[1] = json!(w[1].as_f64().unwrap() + 0.02);
            }
        }
    }
    std::fs::create_dir_all(run.join("frames")).unwrap();
    let first = truth["frames"][0]["frame"].as_i64().unwrap();
    for (i, f) in truth["frames"].as_array().unwrap().iter().enumerate() {
        let n = f["frame"].as_i64().unwrap();
        let failure = if i == 2 {
            json!("no face detected in cam1")
        } else {
            Value::Null
        };
        std::fs::write(
            run.join(format!("frames/{n:04}.json")),
            json!({ "frame": n, "failure": failure }).to_string(),
        )
        .unwrap();
        for cam in ["cam0", "cam1"] {
            let plate = shoot.join(format!("plates/{cam}/plate.{n:04}.png"));
            let mut img = image::open(&plate)
                .unwrap_or_else(|e| panic!("{}: {e}", plate.display()))
                .to_rgb8();
            // A stand-in for the render and landmark lines: a frame-numbered box.
            for x in 20..(60 + n as u32).min(img.width() - 1) {
                img.put_pixel(x, 30, image::Rgb([0, 255, 0]));
                img.put_pixel(x, 90, image::Rgb([0, 255, 0]));
            }
            let dir = run.join(format!("overlays/{cam}"));
            std::fs::create_dir_all(&dir).unwrap();
            img.save(dir.join(format!("{n:04}.png"))).unwrap();
        }
    }
    assert!(first >= 0);
    let path = run.join("solved.json");
    std::fs::write(&path, solved.to_string()).unwrap();
    path
}

fn check_accuracy_numbers(dom: &str, report: &Value) {
    let cells = cells(dom);
    let tracks = report["tracks"].as_array().unwrap();
    assert!(tracks.len() >= 2);
    for (t, v) in tracks
        .iter()
        .zip(report["verdict"]["tracks"].as_array().unwrap())
    {
        let label = t["label"].as_str().unwrap();
        let key = |m: &str, s: &str| format!("{label}:{m}:{s}");
        assert_eq!(
            cells[&key("frames", "count")],
            t["frames"].as_array().unwrap().len().to_string()
        );
        for metric in ["rotation_deg", "translation_mm", "point_mean_mm"] {
            for stat in ["median", "p95"] {
                let k = key(metric, stat);
                let json = &t["all"][metric][stat];
                assert!(json.is_number(), "{k} in report.json");
                assert_eq!(cells.get(&k), Some(&shown(json, 3)), "{k}");
            }
        }
        assert_eq!(v["label"], t["label"]);
        let verdict = if v["pass"] == true {
            "within tolerance"
        } else {
            "outside tolerance"
        };
        assert_eq!(cells[&key("verdict", "pass")], verdict);
    }
    assert_eq!(
        element_text(dom, "verdict"),
        report["verdict"]["line"].as_str().unwrap()
    );
}

#[test]
fn accuracy_report_of_a_synthetic_shoot_in_the_browser() {
    let dir = tempfile::tempdir().unwrap();
    let shoot_toml = synthetic_shoot(dir.path());
    let shoot = shoot_toml.parent().unwrap();
    let solved = solved_run(shoot, &dir.path().join("run"));
    let out = dir.path().join("report");
    let stdout = ok(&[
        "report",
        "--shoot",
        shoot_toml.to_str().unwrap(),
        "--solved",
        &format!("stereo={}", solved.display()),
        "--solved",
        &format!("artist={}", shoot.join("artist_matchmove.chan").display()),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("report.html"), "{stdout}");
    let page = out.join("report.html");
    let size = std::fs::metadata(&page).unwrap().len();
    eprintln!("report.html: {size} bytes");
    assert!(size < MAX_PAGE_BYTES, "{size} bytes");

    let report = read_json(&out.join("report.json"));
    // The layout before several tracks: the first track at the top level, no baseline (the
    // artist's matchmove is one of the --solved tracks).
    assert!(report["solved"].as_str().unwrap().ends_with("solved.json"));
    assert!(report["baseline"].is_null());
    assert_eq!(report["tracks"][0]["label"], "stereo");
    assert_eq!(report["tracks"][1]["label"], "artist");
    assert_eq!(report["frames"], report["tracks"][0]["frames"]);
    // The perturbation: 0.4 deg and 2 mm on every frame, 1 deg of jaw.
    let stereo = &report["tracks"][0]["all"];
    assert!((stereo["rotation_deg"]["median"].as_f64().unwrap() - 0.4).abs() < 1e-6);
    assert!((stereo["translation_mm"]["p95"].as_f64().unwrap() - 2.0).abs() < 1e-6);
    assert!((stereo["jaw_rotation_deg"]["max"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert!((stereo["weights_rms"]["median"].as_f64().unwrap() - 0.02).abs() < 1e-6);
    let failed = report["tracks"][0]["failed"].as_object().unwrap();
    assert_eq!(failed.len(), 1, "{failed:?}");
    let inputs = report["inputs"].as_array().unwrap();
    assert!(
        inputs
            .iter()
            .any(|i| i["role"] == "track stereo" && i["sha256"].as_str().unwrap().len() == 64)
    );

    let loaded = open_in_browser(&page);
    check_accuracy_numbers(&loaded.dom, &report);
    let items = loaded.harness["items"].as_array().unwrap();
    let plots = items.iter().filter(|i| i["tag"] == "svg").count();
    let pictures = items.iter().filter(|i| i["tag"] == "img").count();
    // Headline errors, Fig. 13, jaw/blendshapes, rigid channels; 6 overlays of each camera.
    assert_eq!(plots, 4, "{items:?}");
    assert_eq!(pictures, 12, "{items:?}");
    assert!(loaded.dom.contains("no face detected in cam1"));
    assert!(loaded.dom.contains("Euler X error") && loaded.dom.contains("jaw rotation error"));
}

fn check_calibration_numbers(dom: &str, r: &Value) {
    let cells = cells(dom);
    for c in r["cameras"].as_array().unwrap() {
        let k = |m: &str| format!("camera:{}:{m}", c["name"].as_str().unwrap());
        assert_eq!(cells[&k("fx")], shown(&c["focal_px"][0], 3));
        assert_eq!(cells[&k("cy")], shown(&c["principal_px"][1], 3));
        for (m, j) in [
            ("fov_horizontal", "horizontal"),
            ("fov_vertical", "vertical"),
            ("fov_diagonal", "diagonal"),
        ] {
            assert_eq!(cells[&k(m)], shown(&c["fov_deg"][j], 3), "{m}");
        }
        assert_eq!(
            cells[&k("distortion_max_px")],
            shown(&c["distortion_max_px"], 3)
        );
    }
    for p in r["pairs"].as_array().unwrap() {
        let k = |m: &str| {
            format!(
                "pair:{}:{}:{m}",
                p["a"].as_str().unwrap(),
                p["b"].as_str().unwrap()
            )
        };
        assert_eq!(cells[&k("baseline_m")], shown(&p["baseline_m"], 4));
        assert_eq!(
            cells[&k("vertical_max_px")],
            shown(&p["vertical_max_px"], 4)
        );
        assert_eq!(
            cells[&k("epipolar_max_px")],
            shown(&p["epipolar"]["max_px"], 4)
        );
    }
    for a in r["against"].as_array().unwrap() {
        let k = format!("against:{}:rms_px", a["camera"].as_str().unwrap());
        assert_eq!(cells[&k], shown(&a["rms_px"], 4));
    }
    assert_eq!(
        element_text(dom, "verdict"),
        r["verdict"]["line"].as_str().unwrap()
    );
}

#[test]
fn calibration_reports_of_the_example_rig_and_a_shoot_in_the_browser() {
    let dir = tempfile::tempdir().unwrap();
    // The example rig (its directory: both .cameramodel files) against a copy of cam0 with
    // its focal length 0.2 % longer.
    let cam0 = Path::new(RIG).join("cam0.cameramodel");
    let mut drift = facesolve::calib::read_camera_file(&cam0).unwrap();
    drift.intrinsics[0] *= 1.002;
    drift.intrinsics[1] *= 1.002;
    let refs = dir.path().join("refs");
    std::fs::create_dir(&refs).unwrap();
    facesolve::calib::write_cameramodel(&refs.join("cam0.cameramodel"), &drift).unwrap();
    std::fs::copy(
        Path::new(RIG).join("cam1.cameramodel"),
        refs.join("cam1.cameramodel"),
    )
    .unwrap();
    let out = dir.path().join("rig");
    ok(&[
        "calib",
        "report",
        RIG,
        "--against",
        refs.join("cam0.cameramodel").to_str().unwrap(),
        refs.join("cam1.cameramodel").to_str().unwrap(),
        "--points",
        "500",
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = read_json(&out.join("report.json"));
    assert_eq!(r["cameras"].as_array().unwrap().len(), 2);
    assert!((r["pairs"][0]["baseline_m"].as_f64().unwrap() - 0.3).abs() < 0.01);
    assert!(r["against"][0]["rms_px"].as_f64().unwrap() > 0.05);
    assert!(r["against"][1]["rms_px"].as_f64().unwrap() < 1e-6);
    let page = out.join("report.html");
    let size = std::fs::metadata(&page).unwrap().len();
    eprintln!("example rig report.html: {size} bytes");
    assert!(size < MAX_PAGE_BYTES);
    let loaded = open_in_browser(&page);
    check_calibration_numbers(&loaded.dom, &r);
    // Two distortion maps and two difference maps, each an SVG with its raster.
    let items = loaded.harness["items"].as_array().unwrap();
    assert_eq!(items.iter().filter(|i| i["tag"] == "svg").count(), 4);
    assert_eq!(items.iter().filter(|i| i["tag"] == "image").count(), 4);

    let shoot = synthetic_shoot(dir.path());
    let out = dir.path().join("shoot-report");
    ok(&[
        "calib",
        "report",
        shoot.to_str().unwrap(),
        "--points",
        "500",
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = read_json(&out.join("report.json"));
    assert_eq!(r["cameras"][1]["name"], "cam1");
    assert!(r["pairs"][0]["error"].is_null(), "{}", r["pairs"][0]);
    assert!(
        r["inputs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|i| i["role"] == "shoot manifest")
    );
    let page = out.join("report.html");
    assert!(std::fs::metadata(&page).unwrap().len() < MAX_PAGE_BYTES);
    let loaded = open_in_browser(&page);
    check_calibration_numbers(&loaded.dom, &r);
}

#[test]
fn bad_input_names_the_file_and_writes_no_page() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("ref.chan");
    std::fs::write(&reference, "1 0 0 0.9 180 0 0\n2 0 0 0.9 180 0 1\n").unwrap();
    let far = dir.path().join("far.chan");
    std::fs::write(&far, "100 0 0 0.9 180 0 0\n").unwrap();
    let out = dir.path().join("out");
    let (good, _, err) = facesolve(&[
        "report",
        "--reference",
        reference.to_str().unwrap(),
        "--solved",
        &format!("x={}", far.display()),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!good);
    assert!(
        err.contains("far.chan") && err.contains("share no frame"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "no output for bad input");

    let missing = dir.path().join("nope.cameramodel");
    let out = dir.path().join("calib");
    let (good, _, err) = facesolve(&[
        "calib",
        "report",
        Path::new(RIG).join("cam0.cameramodel").to_str().unwrap(),
        missing.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!good);
    assert!(err.contains("nope.cameramodel"), "{err}");
    assert!(!out.exists());

    // A shoot whose camera file is missing: the manifest and the file are named.
    let manifest = dir.path().join("shoot.toml");
    std::fs::write(
        &manifest,
        "[shoot]\nname = \"t\"\nfps = 24.0\nfirst_frame = 1\nlast_frame = 2\nreference_camera = \"cam0\"\n\n\
         [rig]\nspec = \"demo\"\n\n[[camera]]\nname = \"cam0\"\nmodel = \"cameras/cam0.cameramodel\"\n\
         plates = \"plates/cam0/plate.%04d.exr\"\n",
    )
    .unwrap();
    let (good, _, err) = facesolve(&[
        "calib",
        "report",
        manifest.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!good);
    assert!(
        err.contains("shoot.toml") && err.contains("cam0.cameramodel"),
        "{err}"
    );
    assert!(!out.exists());
}

/// The browser checks can fail: a page that fetches, a picture that does not decode and a plot
/// laid out with no size each trip them.
#[test]
fn the_browser_checks_catch_a_fetch_a_broken_picture_and_an_empty_plot() {
    let dir = tempfile::tempdir().unwrap();
    let page = |name: &str, body: &str| {
        let p = dir.path().join(name);
        let csp = "default-src 'none'; img-src data:; font-src data:; style-src 'unsafe-inline'";
        std::fs::write(
            &p,
            format!(
                "<!DOCTYPE html><html><head><meta http-equiv=\"Content-Security-Policy\" content=\"{csp}\"></head><body>\
                 <svg class=\"plot\" width=\"100\" height=\"50\"><rect width=\"100\" height=\"50\"/></svg>{body}</body></html>"
            ),
        )
        .unwrap();
        p
    };
    let good = page("good.html", "");
    open_in_browser(&good);
    for (name, body) in [
        (
            "fetch.html",
            "<img src=\"http://192.0.2.1/x.png\" width=\"10\" height=\"10\">",
        ),
        (
            "broken.html",
            "<img src=\"data:image/png;base64,AAAA\" width=\"10\" height=\"10\">",
        ),
        (
            "empty.html",
            "<svg class=\"plot\" width=\"0\" height=\"0\"></svg>",
        ),
    ] {
        let p = page(name, body);
        let caught = std::panic::catch_unwind(|| open_in_browser(&p));
        assert!(caught.is_err(), "{name} passed the browser checks");
    }
    // Without the CSP the request goes out (into the dead network): the net log has it.
    let open = dir.path().join("open.html");
    std::fs::write(
        &open,
        "<!DOCTYPE html><html><head></head><body><svg class=\"plot\" width=\"100\" height=\"50\"></svg>\
         <link rel=\"stylesheet\" href=\"http://192.0.2.1/x.css\"></body></html>",
    )
    .unwrap();
    let caught = std::panic::catch_unwind(|| open_in_browser(&open));
    let message = caught
        .err()
        .and_then(|e| e.downcast_ref::<String>().cloned())
        .unwrap_or_default();
    assert!(
        message.contains("network requests") && message.contains("192.0.2.1"),
        "{message}"
    );
}

/// The screenshots of docs/report.md, taken by the same browser on the same kind of pages
/// (a 24-frame shoot so the curves have some length): run with
/// `cargo test -p facesolve --test report_browser -- --ignored screenshots`.
#[test]
#[ignore = "writes docs/img/report/*_html.png"]
fn screenshots_for_the_docs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("shoot");
    ok(&[
        "synth",
        "--preset",
        "stereo-witness",
        "--frames",
        "24",
        "--seed",
        "1",
        "--size",
        "320x240",
        "--shutter-samples",
        "1",
        "--vertex-albedo",
        "--out",
        out.to_str().unwrap(),
    ]);
    let shoot_toml = out.join("shoot.toml");
    let solved = solved_run(&out, &dir.path().join("run"));
    let report = dir.path().join("report");
    ok(&[
        "report",
        "--shoot",
        shoot_toml.to_str().unwrap(),
        "--solved",
        &format!("stereo={}", solved.display()),
        "--solved",
        &format!("artist={}", out.join("artist_matchmove.chan").display()),
        "--out",
        report.to_str().unwrap(),
    ]);
    // The calibration page of `facesolve demo`: the example rig against a drifted recalibration.
    let demo = dir.path().join("demo");
    ok(&[
        "demo",
        "--calibration-only",
        "--out",
        demo.to_str().unwrap(),
    ]);
    let calib = demo.join("calib-report");
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/img/report");
    for (page, png, height) in [
        (
            report.join("report.html"),
            docs.join("report_html.png"),
            2400,
        ),
        (
            calib.join("report.html"),
            docs.join("calib_report_html.png"),
            2000,
        ),
    ] {
        open_in_browser(&page);
        let work = tempfile::tempdir().unwrap();
        let status = Command::new(chromium())
            .args(browser_args(&work.path().join("profile")))
            .arg(format!("--window-size=1280,{height}"))
            .arg("--hide-scrollbars")
            .arg(format!("--screenshot={}", png.display()))
            .arg(format!("file://{}", page.display()))
            .output()
            .expect("run chromium");
        assert!(
            status.status.success(),
            "{}",
            String::from_utf8_lossy(&status.stderr)
        );
        assert!(image::open(&png).unwrap().width() == 1280);
    }
}
