//! A small JSON Schema (2020-12) checker for the keywords hotspot's schemas use — type,
//! const, enum, pattern, properties, required, additionalProperties: false, items,
//! minItems/maxItems, minimum/exclusiveMinimum, oneOf and local `$ref`s — so a test can
//! hold a written document against its published schema without a validator crate.
//! Unknown keywords are refused rather than ignored, so a schema cannot silently outgrow it.

use serde_json::Value;

const KNOWN: [&str; 19] = [
    "$schema",
    "$id",
    "title",
    "description",
    "$defs",
    "type",
    "const",
    "enum",
    "pattern",
    "properties",
    "required",
    "additionalProperties",
    "items",
    "minItems",
    "maxItems",
    "minimum",
    "exclusiveMinimum",
    "oneOf",
    "$ref",
];

/// Every place `value` breaks `schema` (empty: it validates), as "path: problem".
pub fn violations(value: &Value, schema: &Value) -> Vec<String> {
    let mut found = Vec::new();
    check(value, schema, schema, "$", &mut found);
    found
}

fn type_matches(value: &Value, name: &str) -> bool {
    match name {
        "null" => value.is_null(),
        "boolean" => value.is_boolean(),
        "object" => value.is_object(),
        "array" => value.is_array(),
        "string" => value.is_string(),
        "number" => value.is_number(),
        "integer" => value.as_f64().is_some_and(|v| v.fract() == 0.0),
        other => panic!("unknown type {other} in the schema"),
    }
}

fn check(value: &Value, schema: &Value, root: &Value, at: &str, found: &mut Vec<String>) {
    let rules = schema.as_object().unwrap_or_else(|| panic!("schema at {at} is not an object"));
    for key in rules.keys() {
        assert!(KNOWN.contains(&key.as_str()), "schema keyword {key} at {at} is not supported by this checker");
    }
    if let Some(reference) = rules.get("$ref").and_then(Value::as_str) {
        let target = reference.strip_prefix("#/").unwrap_or_else(|| panic!("only local $refs: {reference}"));
        let resolved = target.split('/').fold(root, |node, part| &node[part]);
        assert!(!resolved.is_null(), "unresolved $ref {reference}");
        check(value, resolved, root, at, found);
    }
    let mut fail = |problem: String| found.push(format!("{at}: {problem}"));
    if let Some(kind) = rules.get("type") {
        let names: Vec<&str> = match kind {
            Value::String(s) => vec![s.as_str()],
            Value::Array(list) => list.iter().filter_map(Value::as_str).collect(),
            _ => panic!("bad type at {at}"),
        };
        if !names.iter().any(|n| type_matches(value, n)) {
            fail(format!("{value} is not of type {names:?}"));
            return;
        }
    }
    if let Some(constant) = rules.get("const") {
        if value != constant {
            fail(format!("{value} is not {constant}"));
        }
    }
    if let Some(Value::Array(options)) = rules.get("enum") {
        if !options.contains(value) {
            fail(format!("{value} is not one of {options:?}"));
        }
    }
    if let (Some(pattern), Some(text)) = (rules.get("pattern").and_then(Value::as_str), value.as_str()) {
        if !regex::Regex::new(pattern).unwrap().is_match(text) {
            fail(format!("{text:?} does not match {pattern}"));
        }
    }
    if let Some(number) = value.as_f64() {
        if rules.get("minimum").and_then(Value::as_f64).is_some_and(|m| number < m) {
            fail(format!("{number} is below the minimum"));
        }
        if rules.get("exclusiveMinimum").and_then(Value::as_f64).is_some_and(|m| number <= m) {
            fail(format!("{number} is not above the exclusive minimum"));
        }
    }
    if let Some(Value::Array(options)) = rules.get("oneOf") {
        let passing = options.iter().filter(|o| violations_under(value, o, root, at).is_empty()).count();
        if passing != 1 {
            fail(format!("{value} matches {passing} of the oneOf alternatives, not exactly one"));
        }
    }
    if let Value::Object(fields) = value {
        if let Some(Value::Array(required)) = rules.get("required") {
            for name in required.iter().filter_map(Value::as_str) {
                if !fields.contains_key(name) {
                    fail(format!("required field {name} is missing"));
                }
            }
        }
        let properties = rules.get("properties").and_then(Value::as_object);
        for (name, field) in fields {
            match properties.and_then(|p| p.get(name)) {
                Some(rule) => check(field, rule, root, &format!("{at}.{name}"), found),
                None if rules.get("additionalProperties") == Some(&Value::Bool(false)) => {
                    found.push(format!("{at}: field {name} is not in the schema"))
                }
                None => {}
            }
        }
    }
    if let Value::Array(items) = value {
        let count = items.len() as u64;
        if rules.get("minItems").and_then(Value::as_u64).is_some_and(|m| count < m) {
            found.push(format!("{at}: {count} items, fewer than the minimum"));
        }
        if rules.get("maxItems").and_then(Value::as_u64).is_some_and(|m| count > m) {
            found.push(format!("{at}: {count} items, more than the maximum"));
        }
        if let Some(rule) = rules.get("items") {
            for (k, item) in items.iter().enumerate() {
                check(item, rule, root, &format!("{at}[{k}]"), found);
            }
        }
    }
}

fn violations_under(value: &Value, schema: &Value, root: &Value, at: &str) -> Vec<String> {
    let mut found = Vec::new();
    check(value, schema, root, at, &mut found);
    found
}
