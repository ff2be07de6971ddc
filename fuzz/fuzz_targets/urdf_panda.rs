//! `model_from_urdf_str` on the bundled Panda URDF after a few arbitrary edits (delete a span,
//! insert text, replace a number): mutations that keep most of the document well-formed, so
//! that the validation behind the parser is reached. Never panics; a returned model is valid.
#![no_main]

#[path = "common.rs"]
mod common;

use arbitrary::Arbitrary;
use common::{Num, PANDA_URDF};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
enum Edit {
    /// Delete `len` bytes at `at` (scaled to the document).
    Delete { at: u16, len: u8 },
    /// Insert text at `at`.
    Insert { at: u16, text: String },
    /// Replace the `n`-th number of the document.
    Number { n: u16, value: Num },
    /// Replace the `n`-th quoted attribute value.
    Attribute { n: u16, text: String },
}

#[derive(Arbitrary, Debug)]
struct Input {
    edits: Vec<Edit>,
    tcp: Option<String>,
}

fn boundary(s: &str, at: usize) -> usize {
    let mut i = at.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Byte ranges of maximal runs of number characters.
fn numbers(s: &str) -> Vec<(usize, usize)> {
    let bytes = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i].is_ascii_digit() || (bytes[i] == b'-' && bytes.get(i + 1).is_some_and(u8::is_ascii_digit)) {
            let start = i;
            i += 1;
            while i < bytes.len() && (bytes[i].is_ascii_digit() || b".eE-+".contains(&bytes[i])) {
                i += 1;
            }
            out.push((start, i));
        } else {
            i += 1;
        }
    }
    out
}

fn attributes(s: &str) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut open = None;
    for (i, b) in s.bytes().enumerate() {
        if b == b'"' {
            match open {
                None => open = Some(i + 1),
                Some(start) => {
                    out.push((start, i));
                    open = None;
                }
            }
        }
    }
    out
}

fuzz_target!(|input: Input| {
    let mut text = PANDA_URDF.to_string();
    for edit in input.edits.iter().take(8) {
        let scale = |at: u16, len: usize| (at as usize * len) / (u16::MAX as usize + 1);
        match edit {
            Edit::Delete { at, len } => {
                let start = boundary(&text, scale(*at, text.len()));
                let end = boundary(&text, start + *len as usize);
                text.replace_range(start..end, "");
            }
            Edit::Insert { at, text: t } => {
                let at = boundary(&text, scale(*at, text.len()));
                text.insert_str(at, t);
            }
            Edit::Number { n, value } => {
                let spans = numbers(&text);
                if !spans.is_empty() {
                    let (a, b) = spans[*n as usize % spans.len()];
                    text.replace_range(a..b, &format!("{}", value.get()));
                }
            }
            Edit::Attribute { n, text: t } => {
                let spans = attributes(&text);
                if !spans.is_empty() {
                    let (a, b) = spans[*n as usize % spans.len()];
                    text.replace_range(a..b, t);
                }
            }
        }
    }
    let tcp = input.tcp.as_deref().unwrap_or("panda_hand_tcp");
    if let Ok(model) = nsb_core::urdf::model_from_urdf_str(&text, tcp) {
        common::check_model(&model);
    }
});
