//! How the Foxglove-family viewers read a channel's JSON Schema, ported as a test helper.
//!
//! Lichtblick (`packages/mcap-support/src/parseJsonSchema.ts`, the reader it shares with
//! Foxglove Studio) turns a `jsonschema` channel's schema into datatypes before it shows a
//! message; a schema it cannot read fails the whole topic ("Unsupported type ..."), and every
//! message on it is then dropped ("Received message on channel N without prior channel info").
//! Its rules, as [`read_schema`] applies them:
//! - the schema, and every nested object, has `"type": "object"` (one string) and `properties`;
//! - a field with `oneOf` is an enum: every alternative has a number `const` (its `title`
//!   names the constant), else the schema is refused;
//! - otherwise a field's `type` is one string: `boolean`, `string` (with no `contentEncoding`,
//!   or `base64`: bytes), `number` or `integer` (float64), `object` (read the same way), or
//!   `array` whose `items` is an object schema of type `boolean`, `string` (no
//!   `contentEncoding`), `number`, `integer` or `object`; anything else, a type array such as
//!   `["number", "null"]`, `"null"`, a missing type or an array of arrays, is refused.
//!
//! The reader skips every other keyword. [`unsupported_keywords`] is this project's rule on top:
//! a schema uses only the keywords the reader reads, annotations, and the bounds Foxglove's own
//! schemas carry (`required`, `minimum`, `maximum`), so no schema promises what the viewers do
//! not do (`additionalProperties`, `enum`, `anyOf`, `$ref`, ..). [`check_message`] holds a
//! message to the datatypes: every field it carries is declared, with a value of the declared
//! kind (a number where float64 is declared, never `null`).

use std::collections::BTreeMap;

use serde_json::Value;

/// What a field holds, as the reader declares it.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    Bool,
    String,
    /// A base64 string, read as bytes.
    Bytes,
    Float64,
    /// A `oneOf` of number constants (uint32), by value and title.
    Enum(Vec<(f64, String)>),
    Object(Datatype),
}

/// A declared field: its kind, and whether it is an array of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub kind: Kind,
    pub array: bool,
}

/// An object's fields by name.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Datatype {
    pub fields: BTreeMap<String, Field>,
}

/// Reads `schema` (named `type_name`) as the viewers do, or says why they refuse it.
pub fn read_schema(schema: &Value, type_name: &str) -> Result<Datatype, String> {
    read_object(schema, type_name, &[])
}

fn read_object(schema: &Value, type_name: &str, key_path: &[&str]) -> Result<Datatype, String> {
    if schema.get("type") != Some(&Value::from("object")) {
        return Err(format!("expected \"type\": \"object\" for schema {type_name}, got {:?}", schema.get("type")));
    }
    let Some(properties) = schema.get("properties").and_then(Value::as_object) else {
        return Err(format!("schema {type_name} has no properties object"));
    };
    let mut datatype = Datatype::default();
    for (name, field) in properties {
        let path = [key_path, &[name.as_str()]].concat();
        let field = read_field(field, &format!("{type_name}.{name}"), &path)?;
        datatype.fields.insert(name.clone(), field);
    }
    Ok(datatype)
}

fn read_field(schema: &Value, type_name: &str, path: &[&str]) -> Result<Field, String> {
    let at = path.join(".");
    if let Some(alternatives) = schema.get("oneOf").and_then(Value::as_array) {
        let constants: Option<Vec<(f64, String)>> = alternatives
            .iter()
            .map(|a| {
                let value = a.get("const")?.as_f64()?;
                Some((value, a.get("title").and_then(Value::as_str).unwrap_or_default().to_string()))
            })
            .collect();
        return match constants {
            Some(constants) => Ok(Field { kind: Kind::Enum(constants), array: false }),
            None => Err(format!("unsupported type for {at}: oneOf alternatives must have number values")),
        };
    }
    let scalar = |kind| Ok(Field { kind, array: false });
    match schema.get("type").and_then(Value::as_str) {
        Some("boolean") => scalar(Kind::Bool),
        Some("string") => match schema.get("contentEncoding") {
            None => scalar(Kind::String),
            Some(encoding) if encoding == "base64" => Ok(Field { kind: Kind::Bytes, array: false }),
            Some(other) => Err(format!("unsupported contentEncoding {other} in {at}")),
        },
        Some("number" | "integer") => scalar(Kind::Float64),
        Some("object") => scalar(Kind::Object(read_object(schema, type_name, path)?)),
        Some("array") => {
            let Some(items) = schema.get("items").filter(|items| items.is_object()) else {
                return Err(format!("array {at} has no items schema"));
            };
            let kind = match items.get("type").and_then(Value::as_str) {
                Some("boolean") => Kind::Bool,
                Some("string") if items.get("contentEncoding").is_none() => Kind::String,
                Some("string") => return Err(format!("unsupported contentEncoding for array item {at}")),
                Some("number" | "integer") => Kind::Float64,
                Some("object") => Kind::Object(read_object(items, type_name, path)?),
                _ => return Err(format!("unsupported type {:?} for array item {at}", items.get("type"))),
            };
            Ok(Field { kind, array: true })
        }
        _ => Err(format!("unsupported type {:?} for {at}", schema.get("type"))),
    }
}

/// Keywords the reader reads, annotations, and the bounds of Foxglove's own schemas.
const SUPPORTED_KEYWORDS: [&str; 12] = [
    "type",
    "properties",
    "items",
    "oneOf",
    "const",
    "contentEncoding",
    "title",
    "description",
    "$comment",
    "required",
    "minimum",
    "maximum",
];

/// The keywords of `schema` outside [`SUPPORTED_KEYWORDS`], with where they are.
pub fn unsupported_keywords(schema: &Value) -> Vec<String> {
    fn walk(node: &Value, at: &str, out: &mut Vec<String>) {
        let Some(object) = node.as_object() else { return };
        for (key, value) in object {
            if !SUPPORTED_KEYWORDS.contains(&key.as_str()) {
                out.push(format!("{at}{key}"));
            }
            match key.as_str() {
                "properties" => {
                    for (name, field) in value.as_object().into_iter().flatten() {
                        walk(field, &format!("{at}{name}."), out);
                    }
                }
                "items" => walk(value, &format!("{at}items."), out),
                "oneOf" => {
                    for alternative in value.as_array().into_iter().flatten() {
                        walk(alternative, &format!("{at}oneOf."), out);
                    }
                }
                _ => {}
            }
        }
    }
    let mut out = Vec::new();
    walk(schema, "", &mut out);
    out
}

/// Holds `message` to `datatype`: an object, every field declared, every value of its kind.
pub fn check_message(message: &Value, datatype: &Datatype) -> Result<(), String> {
    check_object(message, datatype, "")
}

fn check_object(value: &Value, datatype: &Datatype, at: &str) -> Result<(), String> {
    let Some(object) = value.as_object() else { return Err(format!("{at}: {value} is not an object")) };
    for (name, value) in object {
        let path = format!("{at}{name}");
        let Some(field) = datatype.fields.get(name) else {
            return Err(format!("{path} is not declared in the schema"));
        };
        if field.array {
            let Some(items) = value.as_array() else { return Err(format!("{path}: {value} is not an array")) };
            for (i, item) in items.iter().enumerate() {
                check_value(item, &field.kind, &format!("{path}[{i}]"))?;
            }
        } else {
            check_value(value, &field.kind, &path)?;
        }
    }
    Ok(())
}

fn check_value(value: &Value, kind: &Kind, at: &str) -> Result<(), String> {
    let fits = match kind {
        Kind::Bool => value.is_boolean(),
        Kind::String => value.is_string(),
        Kind::Bytes => value.as_str().is_some_and(is_base64),
        Kind::Float64 => value.is_number(),
        Kind::Enum(constants) => value.as_f64().is_some_and(|v| constants.iter().any(|(c, _)| *c == v)),
        Kind::Object(datatype) => return check_object(value, datatype, &format!("{at}.")),
    };
    if fits { Ok(()) } else { Err(format!("{at}: {value} is not a {kind:?}")) }
}

fn is_base64(text: &str) -> bool {
    text.len().is_multiple_of(4) && text.bytes().all(|b| b.is_ascii_alphanumeric() || b"+/=".contains(&b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn flat(field: Value) -> Value {
        json!({"type": "object", "properties": {"q0": field}})
    }

    #[test]
    fn the_reader_refuses_a_type_array_null_and_a_missing_type() {
        let error = read_schema(&flat(json!({"type": ["number", "null"]})), "lfrl.Q").unwrap_err();
        assert!(error.contains("unsupported type") && error.contains("q0"), "{error}");
        assert!(read_schema(&flat(json!({"type": "null"})), "x").is_err());
        assert!(read_schema(&flat(json!({"description": "no type"})), "x").is_err());
        assert!(read_schema(&json!({"type": ["object"], "properties": {}}), "x").is_err());
        assert!(read_schema(&json!({"type": "object"}), "x").is_err(), "no properties");
        let field = read_schema(&flat(json!({"type": "number"})), "x").unwrap();
        assert_eq!(field.fields["q0"], Field { kind: Kind::Float64, array: false });
    }

    #[test]
    fn the_reader_reads_arrays_of_scalars_and_objects_but_not_of_arrays() {
        let ok = flat(json!({"type": "array", "items": {"type": "object", "properties": {"x": {"type": "integer"}}}}));
        let datatype = read_schema(&ok, "x").unwrap();
        assert!(datatype.fields["q0"].array);
        let nested = flat(json!({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}));
        assert!(read_schema(&nested, "x").unwrap_err().contains("array item"));
        assert!(read_schema(&flat(json!({"type": "array"})), "x").is_err(), "no items");
        let encoded = flat(json!({"type": "array", "items": {"type": "string", "contentEncoding": "base64"}}));
        assert!(read_schema(&encoded, "x").is_err());
        assert!(read_schema(&flat(json!({"type": "string", "contentEncoding": "hex"})), "x").is_err());
    }

    #[test]
    fn an_enum_is_a_one_of_of_number_constants() {
        let enumeration = flat(json!({"oneOf": [{"title": "A", "const": 0}, {"title": "B", "const": 1}]}));
        let datatype = read_schema(&enumeration, "x").unwrap();
        assert_eq!(datatype.fields["q0"].kind, Kind::Enum(vec![(0.0, "A".into()), (1.0, "B".into())]));
        assert!(check_message(&json!({"q0": 1}), &datatype).is_ok());
        assert!(check_message(&json!({"q0": 2}), &datatype).is_err());
        let strings = flat(json!({"oneOf": [{"const": "a"}]}));
        assert!(read_schema(&strings, "x").unwrap_err().contains("oneOf"));
    }

    #[test]
    fn keywords_the_reader_does_not_read_are_named() {
        let schema = json!({"type": "object", "additionalProperties": false,
            "properties": {"a": {"type": "string", "enum": ["x"]}, "b": {"type": "number", "minimum": 0}}});
        assert_eq!(unsupported_keywords(&schema), ["additionalProperties", "a.enum"]);
    }

    #[test]
    fn a_message_carries_only_declared_fields_of_their_kind() {
        let datatype = read_schema(&flat(json!({"type": "number"})), "x").unwrap();
        assert!(check_message(&json!({}), &datatype).is_ok(), "an absent field is fine");
        assert!(check_message(&json!({"q0": 1.5}), &datatype).is_ok());
        assert!(check_message(&json!({"q0": null}), &datatype).unwrap_err().contains("q0"));
        assert!(check_message(&json!({"q0": 1, "q9": 2}), &datatype).unwrap_err().contains("q9 is not declared"));
    }
}
