//! See fuzz/README.md and `hippo3d::tools::fuzz::map_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hippo3d::tools::fuzz::map_file(data));
