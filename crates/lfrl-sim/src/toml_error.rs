//! Where TOML errors point: the line, column and key of a `toml` deserialization error, for
//! arena files and the CLI's config files alike.

/// A TOML error in `text` as (line, column, message), the message naming the key where the
/// parser's does not: `field `radius`: invalid type: ..`, `duplicate key `y``, and which kinds go
/// in a table that must hold exactly one. Shared by arena files and the CLI's config files.
pub fn describe_toml_error(text: &str, error: &toml::de::Error) -> (usize, usize, String) {
    let offset = error.span().map_or(0, |span| span.start).min(text.len());
    let (line, column) = line_and_column(text, offset);
    let mut message = error.message().trim().replace('\n', " ");
    // serde's words for a table that must hold exactly one of an enum's kinds.
    if let Some(rest) = message.strip_prefix("wanted exactly 1 element, ") {
        let found = if rest.starts_with("more than") { "more than one" } else { "none" };
        message = format!(
            "expected exactly one kind, found {found} (a shape is `circle` or `box`, a motion `rotation` or \
             `waypoint_loop`, a goal rule `grid` or `list`)"
        );
    }
    if message == "duplicate key" {
        // The span is the second occurrence of the key.
        let key: String =
            text[offset..].chars().take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-')).collect();
        if !key.is_empty() {
            message = format!("duplicate key `{key}`");
        }
    }
    // Type errors ("invalid type: string \"far\", expected f32") point at the value and do not
    // name the field.
    if let Some(key) = key_before(text, offset)
        && !message.contains(&format!("`{key}`"))
    {
        message = format!("field `{key}`: {message}");
    }
    (line, column, message)
}

/// 1-based line and column (in characters) of byte `offset` in `text`.
fn line_and_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |index| index + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

/// The key of the `key = value` pair whose value (or an array element of it) starts at
/// `offset` on the same line; `None` when `offset` points at a key or a table.
fn key_before(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |index| index + 1);
    let before = &text[line_start..offset];
    let equals = before.rfind('=')?;
    let value_so_far = &before[equals + 1..];
    let in_value = value_so_far.trim().is_empty()
        || (!value_so_far.contains('{') && value_so_far.matches('[').count() > value_so_far.matches(']').count());
    if !in_value {
        return None;
    }
    let key: String = before[..equals]
        .trim_end()
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        .collect::<Vec<char>>()
        .into_iter()
        .rev()
        .collect();
    (!key.is_empty()).then_some(key)
}
