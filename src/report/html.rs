//! Self-contained HTML pages (docs/report.md, "report.html"): one file with inline SVG plots,
//! PNG pictures as `data:` URIs and the plot font embedded, and a Content-Security-Policy that
//! forbids the browser any fetch, so a page can neither load nor leak anything when opened.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use sha2::{Digest, Sha256};

use super::ReportError;
use super::plot::{FONT, FONT_TTF};

/// No fetch of any kind; images only from `data:`, the font only from `data:`, styles inline.
/// A page that tried to load anything would log a CSP violation (the browser test checks none).
pub const CSP: &str =
    "default-src 'none'; img-src data:; font-src data:; style-src 'unsafe-inline'";

const CSS: &str = "
body { font-family: 'facesolve-plot', sans-serif; margin: 24px auto; max-width: 1520px; color: #222; padding: 0 16px; }
h1 { font-size: 26px; margin-bottom: 4px; } h2 { font-size: 21px; margin-top: 36px; border-bottom: 1px solid #ccc; }
h3 { font-size: 17px; margin-top: 24px; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 14px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f3f3f3; }
.verdict { font-size: 18px; padding: 8px 12px; border-radius: 4px; margin: 12px 0; }
.pass { background: #e3f4e1; border: 1px solid #7cbf73; } .fail { background: #fbe3e1; border: 1px solid #d27b71; }
.note { color: #555; font-size: 14px; }
figure { margin: 12px 0 20px; } figcaption { color: #444; font-size: 14px; margin-top: 4px; max-width: 1200px; }
svg.plot { max-width: 100%; height: auto; display: block; }
.strip { display: flex; flex-wrap: wrap; gap: 6px; }
.strip figure { margin: 0; } .strip img { display: block; border: 1px solid #ccc; }
.strip figcaption { font-size: 12px; }
.strip figure.failed img { border: 3px solid #d62728; }
.swatch { display: inline-block; width: 14px; height: 10px; margin-right: 4px; border: 1px solid #888; }
tr:target { background: #fff4c2; }
code { font-size: 13px; word-break: break-all; }
";

/// Escapes text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

pub fn base64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// An `<img>` of PNG bytes with its size, so layout does not wait for decoding.
pub fn png_img(png: &[u8], w: u32, h: u32, alt: &str) -> String {
    format!(
        "<img src=\"data:image/png;base64,{}\" width=\"{w}\" height=\"{h}\" alt=\"{}\">",
        base64(png),
        escape(alt)
    )
}

/// An inline SVG figure with a caption; the SVG gets the `plot` class (scales to the page).
pub fn figure(svg: &str, caption: &str) -> String {
    let svg = svg.replacen("<svg ", "<svg class=\"plot\" role=\"img\" ", 1);
    format!("<figure>{svg}<figcaption>{caption}</figcaption></figure>\n")
}

/// The whole page: doctype, CSP, the embedded font, the style sheet and `body`.
pub fn document(title: &str, body: &str) -> String {
    let mut s = String::with_capacity(body.len() + FONT_TTF.len() * 4 / 3 + 4096);
    s.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    writeln!(
        s,
        "<meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">"
    )
    .ok();
    s.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    writeln!(s, "<title>{}</title>", escape(title)).ok();
    writeln!(
        s,
        "<style>\n@font-face {{ font-family: '{FONT}'; src: url(data:font/ttf;base64,{}) format('truetype'); }}{CSS}</style>",
        base64(FONT_TTF)
    )
    .ok();
    s.push_str("</head>\n<body>\n");
    s.push_str(body);
    s.push_str("</body>\n</html>\n");
    s
}

/// A number cell with the `data-key` the browser test reads back, `decimals` places.
pub fn num_cell(key: &str, v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!(
            "<td class=\"num\" data-key=\"{}\">{v:.decimals$}</td>",
            escape(key)
        ),
        _ => format!("<td class=\"num\" data-key=\"{}\">-</td>", escape(key)),
    }
}

/// A file named as input of a report, with its SHA-256.
#[derive(Clone, Debug, serde::Serialize)]
pub struct InputFile {
    /// What the file is to the report ("reference", "track stereo", "camera cam0", ...).
    pub role: String,
    pub path: String,
    pub bytes: u64,
    pub sha256: String,
}

/// Hashes a file for the inputs table; the error names it.
pub fn input_file(role: &str, path: &Path) -> Result<InputFile, ReportError> {
    let data = std::fs::read(path).map_err(|source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(InputFile {
        role: role.to_string(),
        path: path.display().to_string(),
        bytes: data.len() as u64,
        sha256: sha256_hex(&data),
    })
}

/// Hashes a set of files as one input (a run's frame records, a camera's overlays): the
/// SHA-256 over each file's name, a NUL, its length as 8 little-endian bytes and its bytes, in
/// the given order; `path` is the directory, `bytes` the total.
pub fn input_dir(role: &str, dir: &Path, files: &[PathBuf]) -> Result<InputFile, ReportError> {
    let mut h = Sha256::new();
    let mut total = 0u64;
    for f in files {
        let data = std::fs::read(f).map_err(|source| ReportError::Read {
            path: f.clone(),
            source,
        })?;
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        h.update(name.as_bytes());
        h.update([0u8]);
        h.update((data.len() as u64).to_le_bytes());
        h.update(&data);
        total += data.len() as u64;
    }
    Ok(InputFile {
        role: format!("{role} ({} files)", files.len()),
        path: dir.display().to_string(),
        bytes: total,
        sha256: h
            .finalize()
            .iter()
            .fold(String::with_capacity(64), |mut s, b| {
                write!(s, "{b:02x}").ok();
                s
            }),
    })
}

pub fn sha256_hex(data: &[u8]) -> String {
    Sha256::digest(data)
        .iter()
        .fold(String::with_capacity(64), |mut s, b| {
            write!(s, "{b:02x}").ok();
            s
        })
}

pub fn inputs_table(inputs: &[InputFile]) -> String {
    let mut s = String::from(
        "<table class=\"inputs\"><tr><th>input</th><th>file</th><th>bytes</th><th>SHA-256</th></tr>\n",
    );
    for i in inputs {
        writeln!(
            s,
            "<tr><td>{}</td><td><code>{}</code></td><td class=\"num\">{}</td><td><code>{}</code></td></tr>",
            escape(&i.role),
            escape(&i.path),
            i.bytes,
            i.sha256
        )
        .ok();
    }
    s.push_str("</table>\n");
    s
}

/// Writes `bytes` to a temporary file beside `path`, then renames it over `path`: a reader
/// (or a crash) never sees a half-written file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let fail = |message: String| ReportError::Write {
        path: path.to_path_buf(),
        message,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".facesolve-")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(|e| {
            fail(format!(
                "cannot create a temporary file in {}: {e}",
                dir.display()
            ))
        })?;
    tmp.write_all(bytes).map_err(|e| fail(e.to_string()))?;
    tmp.as_file().sync_all().map_err(|e| fail(e.to_string()))?;
    // A temporary file is private (0600); a report is meant to be shared like any file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(|e| fail(e.to_string()))?;
    }
    tmp.persist(path).map_err(|e| fail(e.error.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(escape("a<b>&\"c'"), "a&lt;b&gt;&amp;&quot;c&#39;");
    }

    #[test]
    fn document_forbids_fetches_and_embeds_the_font() {
        let page = document("t <1>", "<p>x</p>");
        assert!(page.contains(CSP));
        assert!(page.contains("<title>t &lt;1&gt;</title>"));
        assert!(page.contains("data:font/ttf;base64,"));
        // Nothing in the page points at another file or host.
        assert!(!page.contains("http://") && !page.contains("https://"));
        assert!(!page.contains("src=\"/") && !page.contains("url(/"));
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("report.html");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = std::fs::metadata(&p).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o644);
        }
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        let e = write_atomic(&dir.path().join("missing/x.html"), b"x").unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
    }

    #[test]
    fn sha256_of_abc() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
