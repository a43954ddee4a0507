//! The malformed-file corpus in calib/tests/malformed/: every file gets a `CalibError::Parse`
//! naming the file, the line, and what was expected; none panics. Plus a seeded mutation run
//! over every fixture so that CI exercises the parsers the way the cargo-fuzz target does.

use std::path::{Path, PathBuf};

use facesolve_calib::{
    CalibError, parse_camera_str, parse_cameramodel_str, parse_opencv_str, read_camera_file,
};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/malformed")
}

/// (file, line, what the message must say)
const CORPUS: &[(&str, usize, &str)] = &[
    (
        "truncated.cameramodel",
        5,
        "expected ',' or ']' in the list opened on line 5, got the end of the file",
    ),
    (
        "wrong_count.cameramodel",
        5,
        "LENSMODEL_OPENCV8 takes 12 intrinsics (fx fy cx cy and 8 more), got 11",
    ),
    ("splined_wrong_count.cameramodel", 5, "takes 238 intrinsics"),
    ("nan.cameramodel", 5, "'nan' is not a finite number"),
    (
        "unknown_model.cameramodel",
        2,
        "unknown lens model 'LENSMODEL_CAHVOR': expected LENSMODEL_PINHOLE",
    ),
    (
        "splined_bad_order.cameramodel",
        2,
        "unknown lens model 'LENSMODEL_SPLINED_STEREOGRAPHIC_order=4",
    ),
    (
        "wrong_type.cameramodel",
        10,
        "'imagersize' item 0: expected an integer, got a string",
    ),
    (
        "wrong_type_intrinsics.cameramodel",
        5,
        "'intrinsics': expected a list of numbers, got a string",
    ),
    (
        "huge_number.cameramodel",
        5,
        "number 2e400 overflows a 64-bit float",
    ),
    (
        "huge_integer.cameramodel",
        10,
        "integer 99999999999999999999 does not fit in 64 bits",
    ),
    (
        "unterminated_string.cameramodel",
        2,
        "unterminated string: expected a closing '",
    ),
    (
        "missing_key.cameramodel",
        1,
        "missing key 'imagersize': expected [width, height]",
    ),
    (
        "missing_lensmodel.cameramodel",
        1,
        "missing key 'lensmodel': expected the lens model's name",
    ),
    (
        "missing_camera_matrix.yml",
        1,
        "missing key 'camera_matrix': expected a 3x3 !!opencv-matrix",
    ),
    (
        "code.cameramodel",
        2,
        "got the name '__import__' (code is never evaluated)",
    ),
    (
        "extrinsics_count.cameramodel",
        8,
        "'extrinsics': expected 6 numbers (r then t), got 5",
    ),
    (
        "duplicate_key.cameramodel",
        11,
        "duplicate key 'intrinsics'",
    ),
    (
        "zero_size.cameramodel",
        10,
        "'imagersize': expected two positive integers",
    ),
    ("empty.cameramodel", 3, "empty file: expected a dict"),
    (
        "trailing_garbage.cameramodel",
        6,
        "expected the end of the file after the value, got 'extra'",
    ),
    (
        "opt_inputs_not_bytes.cameramodel",
        2,
        "'optimization_inputs': expected a bytes literal",
    ),
    ("not_utf8.cameramodel", 1, "file is not UTF-8 text"),
    (
        "bad_matrix_shape.yml",
        5,
        "'camera_matrix': expected a 3x3 matrix, got 2x3",
    ),
    (
        "matrix_data_count.yml",
        9,
        "rows x cols = 3 x 3 = 9 but data holds 8 numbers",
    ),
    (
        "six_coefficients.yml",
        11,
        "expected 4, 5, 8, 12 or 14 coefficients, got 6",
    ),
    (
        "missing_image_size.yml",
        1,
        "missing image size: expected 'image_width' and 'image_height'",
    ),
    ("nan_data.yml", 15, "expected finite numbers"),
    ("truncated.yml", 9, "unterminated list: expected ']'"),
    ("skew.yml", 5, "skew K[0][1] = 0.5 is not representable"),
    (
        "bad_dt.yml",
        8,
        "dt: expected \"d\" or \"f\" (double or float), got 'u'",
    ),
    (
        "camera_matrix_string.json",
        6,
        "'camera_matrix': expected an !!opencv-matrix, got a string",
    ),
    (
        "truncated.json",
        16,
        "expected a string key or '}', got the end of the file",
    ),
    (
        "xml_wrong_root.xml",
        2,
        "expected <opencv_storage> as the root element, got <storage>",
    ),
    ("xml_truncated.xml", 16, "not well-formed FileStorage XML"),
    ("xml_dtd.xml", 2, "not well-formed FileStorage XML"),
    ("xml_duplicate_key.xml", 5, "duplicate key 'image_width'"),
    ("xml_nan.xml", 16, ".nan is not a finite number"),
    (
        "xml_wrong_type_id.xml",
        11,
        "expected type_id opencv-matrix or opencv-nd-matrix, got 'opencv-sparse-matrix'",
    ),
    (
        "nd_three_dimensions.yml",
        11,
        "sizes [2, 3, 4]: expected a vector or a 2-D matrix, got 3 dimensions",
    ),
    (
        "nd_huge_sizes.yml",
        11,
        "sizes [1000000, 1000000]: more than 1000000 numbers",
    ),
    (
        "nd_rows_and_sizes.yml",
        11,
        "an opencv-nd-matrix gives its shape as 'sizes', not 'rows'",
    ),
    (
        "nd_missing_sizes.yml",
        10,
        "missing 'sizes' in the opencv-nd-matrix",
    ),
];

#[test]
fn every_malformed_file_gets_a_clear_error() {
    let mut listed: Vec<&str> = CORPUS.iter().map(|c| c.0).collect();
    listed.sort();
    let mut on_disk: Vec<String> = std::fs::read_dir(dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    on_disk.sort();
    assert_eq!(listed, on_disk, "every corpus file has an expectation");

    for &(name, line, expected) in CORPUS {
        let path = dir().join(name);
        match read_camera_file(&path) {
            Err(e @ CalibError::Parse { .. }) => {
                let CalibError::Parse {
                    path: p,
                    line: l,
                    message,
                } = &e
                else {
                    unreachable!()
                };
                assert_eq!(p, &path, "{name}: error names the file");
                assert_eq!(*l, line, "{name}: line ({message})");
                assert!(message.contains(expected), "{name}: message '{message}'");
                let shown = e.to_string();
                assert!(
                    shown.starts_with(&format!("{}:{line}: ", path.display())),
                    "{shown}"
                );
            }
            other => panic!("{name}: expected a parse error, got {other:?}"),
        }
    }
}

/// xorshift64*: a fixed seed so a failure reproduces.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: &[&[u8]] = &[
    b"[",
    b"]",
    b"{",
    b"}",
    b"(",
    b")",
    b",",
    b":",
    b"'",
    b"\"",
    b"#",
    b"\n",
    b"b'",
    b"\\x",
    b"\\",
    b"-",
    b"e",
    b"1e999",
    b"nan",
    b"None",
    b"!!opencv-matrix",
    b"!!opencv-nd-matrix",
    b"sizes: [ 5 ]",
    b"<",
    b">",
    b"</data>",
    b"<_>",
    b" type_id=\"opencv-nd-matrix\"",
    b"&amp;",
    b"rows: 99",
    b"data: [",
    b"   ",
    b"\xff",
    b"%YAML:1.0\n",
    b"99999999999999999999",
    b"0.",
    b".",
    b"LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=4_Ny=4_fov_x_deg=359",
];

fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(v.len() + 1);
        match rng.below(5) {
            0 => v.truncate(at),
            1 if at < v.len() => v[at] = rng.next() as u8,
            2 => {
                let ins = INTERESTING[rng.below(INTERESTING.len())];
                v.splice(at..at, ins.iter().copied());
            }
            3 if at < v.len() => {
                let end = (at + rng.below(40)).min(v.len());
                v.drain(at..end);
            }
            _ => {
                let end = (at + rng.below(80)).min(v.len());
                let chunk: Vec<u8> = v[at..end].to_vec();
                let to = rng.below(v.len() + 1);
                v.splice(to..to, chunk);
            }
        }
    }
    v
}

#[test]
fn mutated_files_never_panic_and_accepted_ones_round_trip() {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    let mut seeds = Vec::new();
    for d in [fixtures.clone(), fixtures.join("opencv_files"), dir()] {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() || p.to_string_lossy().ends_with(".projected.json") {
                continue;
            }
            let ext = p.extension().and_then(|x| x.to_str()).unwrap_or("");
            let is_fixture_json = ext == "json" && !p.to_string_lossy().contains("_opencv");
            if !is_fixture_json {
                seeds.push(std::fs::read(&p).unwrap());
            }
        }
    }
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut accepted, mut rejected) = (0usize, 0usize);
    let path = Path::new("mutant");
    for _ in 0..20_000 {
        let seed = &seeds[rng.below(seeds.len())];
        let bytes = mutate(&mut rng, seed);
        let text = String::from_utf8_lossy(&bytes);
        let _ = parse_cameramodel_str(&text, path);
        let _ = parse_opencv_str(&text, path);
        match parse_camera_str(&text, path) {
            Ok((cam, _)) => {
                accepted += 1;
                // Whatever is accepted writes out and reads back to the same camera.
                let again =
                    parse_cameramodel_str(&facesolve_calib::io::cameramodel::to_string(&cam), path)
                        .unwrap_or_else(|e| panic!("re-read of an accepted mutant failed: {e}"));
                assert_eq!(again.intrinsics, cam.intrinsics);
                assert_eq!(again.lens, cam.lens);
            }
            Err(e) => {
                rejected += 1;
                assert!(matches!(e, CalibError::Parse { .. }), "{e:?}");
            }
        }
    }
    // Both outcomes are exercised.
    assert!(
        accepted > 100 && rejected > 1000,
        "accepted {accepted}, rejected {rejected}"
    );
}
