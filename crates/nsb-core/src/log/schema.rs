//! The three topics, their message structs and their JSON Schemas.
//!
//! The schemas are derived from the messages themselves (a default message is serialised and
//! every field's JSON type read off it), so a field added to [`Report`] appears in the
//! `/nsb/controller` schema without anyone editing a schema by hand.

use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::controller::Report;
use crate::model::VecN;

/// Topic of the measured robot state, `{"q": [7], "dq": [7]}` (rad, rad/s).
pub const TOPIC_STATE: &str = "/nsb/state";
/// Topic of the commanded torque, `{"tau": [7]}` (N·m, gravity included).
pub const TOPIC_COMMAND: &str = "/nsb/command";
/// Topic of the full controller [`Report`] of the step.
pub const TOPIC_CONTROLLER: &str = "/nsb/controller";

/// Schema name of [`TOPIC_STATE`].
pub const SCHEMA_STATE: &str = "nsb.State";
/// Schema name of [`TOPIC_COMMAND`].
pub const SCHEMA_COMMAND: &str = "nsb.Command";
/// Schema name of [`TOPIC_CONTROLLER`].
pub const SCHEMA_CONTROLLER: &str = "nsb.ControllerReport";

/// MCAP schema encoding of every schema (what Foxglove expects for JSON messages).
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// MCAP message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";

/// The message on [`TOPIC_STATE`].
#[derive(Debug, Serialize)]
pub struct StateMessage<'a> {
    /// Joint positions, rad.
    pub q: &'a VecN,
    /// Joint velocities, rad/s.
    pub dq: &'a VecN,
}

/// The message on [`TOPIC_COMMAND`].
#[derive(Debug, Serialize)]
pub struct CommandMessage<'a> {
    /// The commanded joint torque (gravity compensation included), N·m.
    pub tau: &'a VecN,
}

/// One topic: its name, schema name and JSON Schema text.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSchema {
    /// The topic, e.g. [`TOPIC_STATE`].
    pub topic: &'static str,
    /// The schema's name, e.g. [`SCHEMA_STATE`].
    pub name: &'static str,
    /// The JSON Schema (draft 2020-12), as written into the MCAP schema record.
    pub schema: String,
}

/// The three topics with their schemas, in the order their channels are written.
pub fn topic_schemas() -> [TopicSchema; 3] {
    let zeros = VecN::zeros();
    let state = serde_json::to_value(StateMessage { q: &zeros, dq: &zeros }).expect("state serialises");
    let command = serde_json::to_value(CommandMessage { tau: &zeros }).expect("command serialises");
    let report = serde_json::to_value(Report::default()).expect("report serialises");
    [
        TopicSchema {
            topic: TOPIC_STATE,
            name: SCHEMA_STATE,
            schema: object_schema(SCHEMA_STATE, "Measured joint state (q rad, dq rad/s).", &state),
        },
        TopicSchema {
            topic: TOPIC_COMMAND,
            name: SCHEMA_COMMAND,
            schema: object_schema(SCHEMA_COMMAND, "Commanded joint torque τ, N·m, gravity included.", &command),
        },
        TopicSchema {
            topic: TOPIC_CONTROLLER,
            name: SCHEMA_CONTROLLER,
            schema: object_schema(
                SCHEMA_CONTROLLER,
                "nsb_core::Report: every quantity of one controller step (SI units).",
                &report,
            ),
        },
    ]
}

/// A JSON Schema of an object with exactly the fields of `example`, each typed after its value.
fn object_schema(title: &str, description: &str, example: &Value) -> String {
    let fields = example.as_object().expect("messages serialise as JSON objects");
    let mut properties = Map::new();
    for (name, value) in fields {
        properties.insert(name.clone(), value_schema(value));
    }
    let required: Vec<Value> = fields.keys().map(|k| Value::String(k.clone())).collect();
    let schema = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    });
    serde_json::to_string_pretty(&schema).expect("schema serialises")
}

fn value_schema(value: &Value) -> Value {
    match value {
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer", "minimum": 0 }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => {
            let item = items.first().map(value_schema).unwrap_or_else(|| json!({}));
            json!({ "type": "array", "items": item, "minItems": items.len(), "maxItems": items.len() })
        }
        Value::Object(_) => json!({ "type": "object" }),
        Value::Null => json!({}),
    }
}
