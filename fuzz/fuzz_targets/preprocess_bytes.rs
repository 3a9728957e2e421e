//! Image bytes → preprocessed tensor: any input is an image or a clear error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = wint3r::preprocess::from_bytes(data, "fuzz.png".as_ref(), Default::default(), None) {
        assert_eq!(p.tensor.shape()[0], 3);
    }
});
