//! manifest.json text → checked contract: accepted or a typed error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = wint3r::model::contract::Manifest::parse(text, "manifest.json".as_ref());
    }
});
