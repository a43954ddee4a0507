//! Arbitrary bytes as the model store's manifest.json: no panic; a manifest that loads makes
//! the store verify (every model missing or mismatched, none verified from a bogus manifest).
#![no_main]

use facesolve::networks::ModelStore;
use facesolve_fuzz::{scratch, scratch_dir};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    std::fs::create_dir_all(scratch_dir().join("models")).unwrap();
    scratch("models/manifest.json", data);
    let store = ModelStore::at(scratch_dir());
    if store.manifest().is_ok() {
        for status in store.verify() {
            assert!(
                status.problem.is_some(),
                "{:?} verified from a fuzzed manifest",
                status.id
            );
        }
    }
});
