//! The one description of every key: the `section!` macro declares a section's struct fields
//! and, from the same lines, its defaults, its keys' documentation, units and ranges, the
//! per-key parser (with the file's positions) and the TOML the shipped file is generated from.

use crate::ConfigError;
use std::fmt::Write as _;

/// One key of the configuration as the description states it.
#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    /// Dotted path, e.g. `safety.v_max_mps`.
    pub path: String,
    /// What the key does (the field's doc comment, one line per doc line).
    pub doc: &'static str,
    /// Unit, e.g. `m/s` (empty: none).
    pub unit: &'static str,
    /// Closed range every number of the value must lie in (each element of a list).
    pub range: Option<(f64, f64)>,
    /// The value: in [`crate::Config::description`], the default.
    pub value: toml::Value,
}

/// A section of the file: what `section!` implements (and `Config` by hand).
pub(crate) trait Section {
    /// The struct's doc comment, the table's comment in the generated file.
    fn doc(&self) -> &'static str;
    /// The keys of this section that hold values (not sub-tables), with their current values.
    fn own_keys(&self, prefix: &str, out: &mut Vec<Key>);
    /// The sub-tables, in order.
    fn subs(&self) -> Vec<(&'static str, &dyn Section)>;
    /// A sub-table by name.
    fn sub_mut(&mut self, name: &str) -> Option<&mut dyn Section>;
    /// Parses `text` (one TOML value) into key `name`; `None`: no such key.
    fn set(&mut self, name: &str, text: &str) -> Option<Result<(), String>>;
}

/// Every key of `s` and its sub-tables, depth first, in file order.
pub(crate) fn keys_of(s: &dyn Section, prefix: &str, out: &mut Vec<Key>) {
    s.own_keys(prefix, out);
    for (name, sub) in s.subs() {
        keys_of(sub, &join(prefix, name), out);
    }
}

pub(crate) fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// A value as TOML (a value the TOML data model cannot hold says why, as a string).
pub(crate) fn to_value<T: serde::Serialize>(v: &T) -> toml::Value {
    toml::Value::try_from(v).unwrap_or_else(|e| toml::Value::String(format!("<{e}>")))
}

/// Declares a section: its struct (the fields exactly as written, with their doc comments),
/// its `Default` and its description. Each key reads
/// `/// doc` `name: Type = default, unit "m/s", range [lo, hi];` (unit and range optional);
/// sub-tables follow in `sections { /// doc name: Type, }`.
macro_rules! section {
    (@range) => {
        None
    };
    (@range $lo:expr, $hi:expr) => {
        Some(($lo, $hi))
    };
    (
        $(#[doc = $sdoc:literal])*
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $field:ident: $ty:ty = $default:expr
                    $(, unit $unit:literal)? $(, range [$lo:expr, $hi:expr])?;
            )*
        }
        $(sections {
            $(
                $(#[doc = $subdoc:literal])*
                $sub:ident: $subty:ty,
            )*
        })?
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, PartialEq, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                $(#[doc = $doc])*
                pub $field: $ty,
            )*
            $($(
                $(#[doc = $subdoc])*
                pub $sub: $subty,
            )*)?
        }

        impl Default for $name {
            fn default() -> Self {
                $name {
                    $($field: $default,)*
                    $($($sub: <$subty>::default(),)*)?
                }
            }
        }

        impl $crate::keys::Section for $name {
            fn doc(&self) -> &'static str {
                concat!($($sdoc, "\n",)*)
            }
            fn own_keys(&self, prefix: &str, out: &mut Vec<$crate::keys::Key>) {
                $(
                    out.push($crate::keys::Key {
                        path: $crate::keys::join(prefix, stringify!($field)),
                        doc: concat!($($doc, "\n",)*),
                        unit: concat!("" $(, $unit)?),
                        range: section!(@range $($lo, $hi)?),
                        value: $crate::keys::to_value(&self.$field),
                    });
                )*
            }
            fn subs(&self) -> Vec<(&'static str, &dyn $crate::keys::Section)> {
                vec![$($((stringify!($sub), &self.$sub as &dyn $crate::keys::Section),)*)?]
            }
            fn sub_mut(&mut self, _name: &str) -> Option<&mut dyn $crate::keys::Section> {
                $($(
                    if _name == stringify!($sub) {
                        return Some(&mut self.$sub as &mut dyn $crate::keys::Section);
                    }
                )*)?
                None
            }
            fn set(&mut self, name: &str, text: &str) -> Option<Result<(), String>> {
                $(
                    if name == stringify!($field) {
                        return Some(
                            <$ty as serde::Deserialize>::deserialize(
                                toml::de::ValueDeserializer::new(text),
                            )
                            .map(|v| self.$field = v)
                            .map_err(|e| e.message().trim().replace('\n', " ")),
                        );
                    }
                )*
                None
            }
        }
    };
}

/// Writes a doc comment as `#` lines.
fn comment(out: &mut String, doc: &str) {
    for line in doc.lines() {
        let line = line.strip_prefix(' ').unwrap_or(line);
        if line.is_empty() {
            out.push_str("#\n");
        } else {
            let _ = writeln!(out, "# {line}");
        }
    }
}

/// The TOML of section `s` at `path` and its sub-tables: each table with its doc, each key
/// with its doc above it and its unit and range beside it.
pub(crate) fn write_toml(s: &dyn Section, path: &str, out: &mut String) {
    if !path.is_empty() {
        out.push('\n');
        comment(out, s.doc());
        let _ = writeln!(out, "[{path}]");
    }
    let mut keys = Vec::new();
    s.own_keys(path, &mut keys);
    for k in &keys {
        comment(out, k.doc);
        let name = k.path.rsplit('.').next().unwrap_or(&k.path);
        let mut line = format!("{name} = {}", k.value);
        let mut note = Vec::new();
        if !k.unit.is_empty() {
            note.push(format!("[{}]", k.unit));
        }
        if let Some((lo, hi)) = k.range {
            note.push(format!("{lo}..{hi}"));
        }
        if !note.is_empty() {
            while line.len() < 32 {
                line.push(' ');
            }
            let _ = write!(line, " # {}", note.join(", "));
        }
        out.push_str(&line);
        out.push('\n');
    }
    for (name, sub) in s.subs() {
        write_toml(sub, &join(path, name), out);
    }
}

/// 1-based line and column (in characters) of byte `offset` of `text`.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[start..].chars().count() + 1)
}

/// The value's text as it stands in the file, on one line (an error's `Display` cuts it to
/// what it may quote: [`crate::clip`]).
pub(crate) fn short(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Reads table `t` of the file into section `s`, collecting every unknown key and every value
/// of the wrong type (each with its position); the rest of the file is still read.
pub(crate) fn read_table(
    s: &mut dyn Section,
    prefix: &str,
    t: &dyn toml_edit::TableLike,
    text: &str,
    errors: &mut Vec<ConfigError>,
) {
    for (name, item) in t.iter() {
        let path = join(prefix, name);
        let key_at = t
            .get_key_value(name)
            .and_then(|(k, _)| k.span())
            .map(|r| line_col(text, r.start));
        let item_at = item.span().map(|r| line_col(text, r.start)).or(key_at);
        if let Some(sub) = s.sub_mut(name) {
            match item.as_table_like() {
                Some(table) => read_table(sub, &path, table, text, errors),
                None => errors.push(ConfigError {
                    key: path.clone(),
                    rule: format!("must be a table ([{path}])"),
                    value: item.span().map(|r| short(&text[r])),
                    at: item_at,
                }),
            }
            continue;
        }
        let value_text = match item {
            toml_edit::Item::Value(v) => v
                .span()
                .map(|r| text[r].to_string())
                .unwrap_or_else(|| v.to_string()),
            _ => String::new(),
        };
        let known = {
            let mut own = Vec::new();
            s.own_keys(prefix, &mut own);
            let names: Vec<String> = own
                .iter()
                .map(|k| k.path.rsplit('.').next().unwrap_or("").to_string())
                .chain(s.subs().iter().map(|(n, _)| n.to_string()))
                .collect();
            if names.iter().any(|n| n == name) {
                Ok(())
            } else {
                Err(names)
            }
        };
        if let Err(names) = known {
            // an edit distance of 3 or less needs lengths within 3 (and a 1 MB key would
            // take long)
            let chars = name.chars().count();
            let hint = names
                .iter()
                .filter(|n| n.chars().count().abs_diff(chars) <= 3)
                .map(|n| (distance(n, name), n))
                .filter(|(d, _)| *d <= 3)
                .min()
                .map(|(_, n)| format!("; did you mean `{n}`?"))
                .unwrap_or_default();
            let within = if prefix.is_empty() {
                "at the top level".to_string()
            } else {
                format!("in [{prefix}]")
            };
            errors.push(ConfigError {
                key: path,
                rule: format!("unknown field `{name}` {within}{hint}"),
                value: None,
                at: key_at,
            });
            continue;
        }
        if !matches!(item, toml_edit::Item::Value(_)) {
            errors.push(ConfigError {
                key: path,
                rule: "must be a value, not a table".into(),
                value: None,
                at: item_at,
            });
            continue;
        }
        if let Some(Err(rule)) = s.set(name, &value_text) {
            errors.push(ConfigError {
                key: path,
                rule,
                value: Some(short(&value_text)),
                at: item_at,
            });
        }
    }
}

/// Where key `path` (`a.b.c` or `a.b.c[i]`) stands in the file, and its text there.
pub(crate) fn locate(
    doc: &toml_edit::Table,
    path: &str,
    text: &str,
) -> Option<((usize, usize), String)> {
    let (path, index) = match path.split_once('[') {
        Some((p, rest)) => (p, rest.trim_end_matches(']').parse::<usize>().ok()),
        None => (path, None),
    };
    let mut parts = path.split('.').peekable();
    let mut table: &dyn toml_edit::TableLike = doc;
    while let Some(part) = parts.next() {
        let item = table.get(part)?;
        if parts.peek().is_some() {
            table = item.as_table_like()?;
            continue;
        }
        let value = item.as_value()?;
        let value = match index {
            Some(i) => value.as_array()?.get(i)?,
            None => value,
        };
        let span = value.span()?;
        return Some((line_col(text, span.start), short(&text[span])));
    }
    None
}

/// Edit distance, for "did you mean".
fn distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = if ca == *cb {
                prev
            } else {
                1 + prev.min(row[j]).min(row[j + 1])
            };
            prev = cur;
        }
    }
    row[b.len()]
}
