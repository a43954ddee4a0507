//! Arbitrary text through the shoot.toml parser: no panic, and an accepted manifest writes out
//! and parses back to the same manifest.
#![no_main]

use std::path::Path;

use facesolve::cameras::ShootManifest;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = ShootManifest::parse(&text, Path::new("shoot.toml")) {
        let again = ShootManifest::parse(&m.to_toml(), Path::new("again.toml"))
            .expect("an accepted manifest must read back");
        assert_eq!(again, m);
    }
});
