//! Bounds on a URDF document (issue 27, item 3): a 1 MB file of 40,000 nested unknown elements
//! killed the process with SIGSEGV (a stack overflow in urdf-rs's recursive conversion). Depth
//! and size are bounded before parsing, on every entry point (text, file, builder), and a
//! DOCTYPE with an internal subset is refused by name; the depth of each document is known by
//! construction here, not measured by the code under test.
#![cfg(feature = "urdf")]

use std::path::PathBuf;

use nsb_core::urdf::{
    model_from_urdf_file, model_from_urdf_str, ModelBuilder, MAX_URDF_BYTES, MAX_URDF_DEPTH, PANDA_TCP,
};
use nsb_core::{Error, Model};

const PANDA: &str = include_str!("../../../assets/panda/panda.urdf");

fn panda() -> Model {
    model_from_urdf_str(PANDA, PANDA_TCP).expect("the bundled Panda loads")
}

/// The Panda with `inner` inserted right after `anchor` (which must occur once).
fn panda_with(anchor: &str, inner: &str) -> String {
    assert_eq!(PANDA.matches(anchor).count(), 1, "{anchor:?} is not unique");
    PANDA.replacen(anchor, &format!("{anchor}{inner}"), 1)
}

/// `levels` nested `<tag>` elements, the innermost self-closing when `self_closing` (it still
/// counts as a level), with `between` (a comment, CDATA, text, …) between each opening tag.
fn nest(tag: &str, levels: usize, self_closing: bool, between: &str) -> String {
    let open = levels - usize::from(self_closing);
    let mut text = String::new();
    for _ in 0..open {
        text.push_str(&format!("<{tag} a=\"1\">{between}"));
    }
    if self_closing {
        text.push_str(&format!("<{tag}/>"));
    }
    for _ in 0..open {
        text.push_str(&format!("</{tag}>"));
    }
    text
}

/// Where a nesting can start, and the depth of that element's parent (`<robot>` is depth 1).
const PLACES: [(&str, usize); 3] = [
    // Right under <robot>.
    ("<robot name=\"panda\">", 1),
    // Inside a link (robot/link).
    ("<link name=\"panda_link3\">", 2),
    // Inside a link's visual (robot/link/visual).
    ("<link name=\"panda_link0\">\n    <visual>", 3),
];

/// A unique path in the temporary directory for `name`.
fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("nsb-urdf-limits-{}-{name}.urdf", std::process::id()))
}

/// Loads `text` through every entry point: the string and file functions, and a builder on
/// each; all must agree (the same model, or errors with the same reason).
fn load_everywhere(text: &str, name: &str) -> Result<Model, Error> {
    let path = temp_path(name);
    std::fs::write(&path, text).unwrap();
    let results = [
        model_from_urdf_str(text, PANDA_TCP),
        model_from_urdf_file(&path, PANDA_TCP),
        ModelBuilder::new(PANDA_TCP).build_str(text),
        ModelBuilder::new(PANDA_TCP).build_file(&path),
    ];
    std::fs::remove_file(&path).unwrap();
    let [first, rest @ ..] = results;
    for other in rest {
        assert_eq!(other, first, "{name}: the entry points disagree");
    }
    first
}

fn expect_document_error(result: Result<Model, Error>, needle: &str) -> String {
    match result {
        Err(Error::Urdf { element, reason }) => {
            assert_eq!(element, "document", "{reason}");
            assert!(reason.contains(needle), "{reason:?} does not say {needle:?}");
            reason
        }
        other => panic!("expected a document error saying {needle:?}, got {other:?}"),
    }
}

/// Nestings that reach exactly `MAX_URDF_DEPTH` load (unknown elements are ignored, so the
/// model is the Panda's); one level more is refused, naming the bound: at every place, with
/// and without a self-closing innermost element, with comments, CDATA, processing instructions
/// or text between the levels (none of which nests).
#[test]
fn nesting_at_and_beyond_the_bound() {
    let reference = panda();
    let betweens = ["", "<!-- <x> -->", "<![CDATA[<x>]]>", "<?pi <x> ?>", "text &amp; <y/>"];
    let mut cases = 0;
    for (anchor, parent_depth) in PLACES {
        for self_closing in [false, true] {
            for between in betweens {
                // `<y/>` in the text adds one level below each `<x>` it follows.
                let extra = usize::from(between.contains("<y/>"));
                for below in [2, 1] {
                    let levels = MAX_URDF_DEPTH - parent_depth - extra * usize::from(!self_closing) - below + 1;
                    let text = panda_with(anchor, &nest("x", levels, self_closing, between));
                    let name = format!("deep-{cases}");
                    let model = load_everywhere(&text, &name).unwrap_or_else(|e| panic!("{anchor} {between:?}: {e}"));
                    assert_eq!(model, reference);
                    cases += 1;
                }
                let levels = MAX_URDF_DEPTH - parent_depth + 1;
                let text = panda_with(anchor, &nest("x", levels, self_closing, between));
                let reason = expect_document_error(load_everywhere(&text, &format!("deep-{cases}")), "MAX_URDF_DEPTH");
                assert!(reason.contains(&format!("more than {MAX_URDF_DEPTH} deep")), "{reason}");
                cases += 1;
            }
        }
    }
    assert_eq!(cases, PLACES.len() * 2 * betweens.len() * 3);
}

/// The input: 40,000 nested unknown elements (about 1 MB), and deeper, are an error,
/// not a stack overflow (on main: SIGSEGV at 30,000, which kills this test binary).
#[test]
fn far_beyond_the_bound_is_an_error_not_a_crash() {
    for levels in [30_000, 40_000, 120_000] {
        let text = format!("<robot name=\"r\">{}</robot>", nest("x", levels, false, ""));
        expect_document_error(load_everywhere(&text, &format!("far-{levels}")), "MAX_URDF_DEPTH");
        // Unclosed, and inside the Panda.
        let unclosed = format!("<robot name=\"r\">{}", "<x>".repeat(levels));
        expect_document_error(model_from_urdf_str(&unclosed, PANDA_TCP), "MAX_URDF_DEPTH");
        let text = panda_with("<link name=\"panda_link5\">", &nest("visual", levels, true, ""));
        expect_document_error(model_from_urdf_str(&text, PANDA_TCP), "MAX_URDF_DEPTH");
    }
}

/// A document of exactly `MAX_URDF_BYTES` loads; one byte more is refused, naming the bound,
/// from text and from a file (which is read no further than the bound: /dev/zero too).
#[test]
fn size_at_and_beyond_the_bound() {
    let reference = panda();
    let pad = |len: usize| {
        // A comment after the root element: the model is the Panda's.
        let fill = len - PANDA.len() - "<!---->".len();
        format!("{PANDA}<!--{}-->", " ".repeat(fill))
    };
    let at = pad(MAX_URDF_BYTES);
    assert_eq!(at.len(), MAX_URDF_BYTES);
    assert_eq!(load_everywhere(&at, "size-at").unwrap(), reference);
    let beyond = pad(MAX_URDF_BYTES + 1);
    let reason = expect_document_error(model_from_urdf_str(&beyond, PANDA_TCP), "MAX_URDF_BYTES");
    assert!(reason.contains(&(MAX_URDF_BYTES + 1).to_string()), "{reason}");
    let path = temp_path("size-beyond");
    std::fs::write(&path, &beyond).unwrap();
    let reason = expect_document_error(model_from_urdf_file(&path, PANDA_TCP), "MAX_URDF_BYTES");
    std::fs::remove_file(&path).unwrap();
    assert!(reason.contains("size-beyond"), "{reason}");
    if std::path::Path::new("/dev/zero").exists() {
        expect_document_error(model_from_urdf_file("/dev/zero", PANDA_TCP), "MAX_URDF_BYTES");
    }
}

/// A DOCTYPE with an internal subset is refused, saying so (issue 27, item 16: on main "no root
/// element"); a DOCTYPE without one loads, its external identifier never read (a file that does
/// not exist), also with `[` inside a quoted literal; an entity the document references is never
/// expanded (an error, not its text).
#[test]
fn doctype_subsets_are_refused_by_name() {
    let reference = panda();
    let with_prolog = |prolog: &str| PANDA.replacen("<robot ", &format!("{prolog}\n<robot "), 1);
    for subset in [
        "<!DOCTYPE robot [ <!ELEMENT robot ANY> ]>",
        "<!DOCTYPE robot [ <!ENTITY x \"y\"> ]>",
        "<!DOCTYPE robot SYSTEM \"robot.dtd\" [ <!ENTITY x SYSTEM \"file:///etc/hostname\"> ]>",
        "<!DOCTYPE robot[]>",
    ] {
        expect_document_error(load_everywhere(&with_prolog(subset), "subset"), "internal subset");
    }
    for plain in [
        "<!DOCTYPE robot>",
        "<!DOCTYPE robot SYSTEM \"/nonexistent/nsb-robot.dtd\">",
        "<!DOCTYPE robot PUBLIC \"-//x//[y]//EN\" \"file:///nonexistent/[robot].dtd\">",
    ] {
        assert_eq!(load_everywhere(&with_prolog(plain), "plain").unwrap(), reference, "{plain}");
    }
    let referenced = with_prolog("<!DOCTYPE robot SYSTEM \"/etc/hostname\">").replacen(
        "<robot name=\"panda\">",
        "<robot name=\"&hostname;\">",
        1,
    );
    assert!(model_from_urdf_str(&referenced, PANDA_TCP).is_err());
}
