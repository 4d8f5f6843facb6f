#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| renderloc::fuzzing::gltf(data));
