//! `model_from_urdf_str` on arbitrary bytes (lossy UTF-8): it returns a model or an error,
//! never panics; a model it returns is valid (7 joints, finite, positive masses, lower < upper).
#![no_main]

#[path = "common.rs"]
mod common;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    for tcp in ["panda_hand_tcp", "tcp"] {
        if let Ok(model) = nsb_core::urdf::model_from_urdf_str(&text, tcp) {
            common::check_model(&model);
        }
    }
});
