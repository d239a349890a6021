//! Property test of configuration loading (issue 14): whatever a file holds, loading it never
//! panics and either succeeds or refuses with a message naming a key.
//!
//! Two generators: arbitrary TOML documents (tables of random keys, some of them real section
//! and key names, and random values of every TOML type), and the default configuration with one
//! key replaced by an arbitrary value, removed, or given an unknown sibling, for every key of
//! `config/default.toml`. Each case is a file loaded through `BedsideSettings::load_with_env`,
//! as `bedside config check` loads it.
//!
//! Bounded by proptest's case count (256 per property by default, a few seconds in
//! `cargo test --workspace`). To run it longer:
//!
//! ```sh
//! PROPTEST_CASES=100000 cargo test --release --test config_fuzz
//! ```

mod common;

use bedside::settings::{ConfigError, DEFAULT_TOML};
use proptest::prelude::*;

use common::load_profile as load;

/// The refusal names something to fix: a key, a section, or the place in the file.
fn assert_names_a_key(toml: &str, e: &ConfigError) {
    let text = e.to_string();
    let named = match e {
        ConfigError::Value { key, .. } => !key.is_empty(),
        ConfigError::Invalid(issues) => {
            !issues.is_empty() && issues.iter().all(|i| !i.key.is_empty())
        }
        ConfigError::MissingSections(sections) => !sections.is_empty(),
        ConfigError::Syntax { message, .. } => message.contains("line"),
        ConfigError::InheritDefaults(_) => text.contains("inherit_defaults"),
        // The layers themselves: the `config` crate names the key of a conflict it finds.
        ConfigError::Read(_) => text.contains("key") || text.contains('`'),
        ConfigError::Load(_) => false,
    };
    assert!(named, "a refusal that names no key: {text}\nfor:\n{toml}");
}

fn check(toml: &str) {
    if let Err(e) = load(toml) {
        assert_names_a_key(toml, &e);
    }
}

/// A scalar of any TOML type, with the edges that break careless code.
fn scalar() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        any::<bool>().prop_map(toml::Value::Boolean),
        any::<i64>().prop_map(toml::Value::Integer),
        prop_oneof![
            Just(0i64),
            Just(-1),
            Just(1),
            Just(i64::MAX),
            Just(i64::MIN)
        ]
        .prop_map(toml::Value::Integer),
        any::<f64>().prop_map(toml::Value::Float),
        prop_oneof![
            Just(0.0f64),
            Just(-0.0),
            Just(1e-300),
            Just(1e308),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
        ]
        .prop_map(toml::Value::Float),
        ".{0,12}".prop_map(toml::Value::String),
        prop_oneof![
            Just("sim"),
            Just("home"),
            Just("fetch"),
            Just("tokio"),
            Just("cross-coupled-pi"),
        ]
        .prop_map(|s| toml::Value::String(s.to_string())),
    ]
}

/// Any TOML value: scalars, arrays and tables, nested a few levels.
fn value() -> impl Strategy<Value = toml::Value> {
    scalar().prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(toml::Value::Array),
            prop::collection::btree_map(key(), inner, 0..4)
                .prop_map(|m| toml::Value::Table(m.into_iter().collect())),
        ]
    })
}

/// A key: often a real one, sometimes anything.
fn key() -> impl Strategy<Value = String> {
    let real: Vec<String> = leaves(&defaults())
        .into_iter()
        .flat_map(|(path, _)| {
            path.into_iter().filter_map(|s| match s {
                Step::Key(k) => Some(k),
                Step::Index(_) => None,
            })
        })
        .collect();
    prop_oneof![
        3 => prop::sample::select(real),
        1 => "[a-z_]{1,10}",
        1 => ".{1,8}",
    ]
}

fn defaults() -> toml::Table {
    toml::from_str(DEFAULT_TOML).expect("the defaults are TOML")
}

#[derive(Debug, Clone, PartialEq)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every leaf of `table` (a scalar, or an empty array or table), with its path.
fn leaves(table: &toml::Table) -> Vec<(Vec<Step>, toml::Value)> {
    fn walk(path: Vec<Step>, v: &toml::Value, out: &mut Vec<(Vec<Step>, toml::Value)>) {
        match v {
            toml::Value::Table(t) if !t.is_empty() => {
                for (k, v) in t {
                    let mut p = path.clone();
                    p.push(Step::Key(k.clone()));
                    walk(p, v, out);
                }
            }
            toml::Value::Array(a) if !a.is_empty() => {
                for (i, v) in a.iter().enumerate() {
                    let mut p = path.clone();
                    p.push(Step::Index(i));
                    walk(p, v, out);
                }
            }
            _ => out.push((path, v.clone())),
        }
    }
    let mut out = Vec::new();
    walk(Vec::new(), &toml::Value::Table(table.clone()), &mut out);
    out
}

/// What is done to one key of the defaults.
#[derive(Debug, Clone)]
enum Mutation {
    Replace(toml::Value),
    Remove,
    AddSibling(String, toml::Value),
}

/// Applies `mutation` at `path` of `root` (a path taken from [`leaves`] of it).
fn mutate(root: &mut toml::Value, path: &[Step], mutation: Mutation) {
    let Some((last, parents)) = path.split_last() else {
        return;
    };
    let mut at = root;
    for step in parents {
        at = match (step, at) {
            (Step::Key(k), toml::Value::Table(t)) => t.get_mut(k).expect("path from leaves"),
            (Step::Index(i), toml::Value::Array(a)) => &mut a[*i],
            _ => return,
        };
    }
    match (last, at, mutation) {
        (Step::Key(k), toml::Value::Table(t), Mutation::Replace(v)) => {
            t.insert(k.clone(), v);
        }
        (Step::Key(k), toml::Value::Table(t), Mutation::Remove) => {
            t.remove(k);
        }
        (Step::Key(_), toml::Value::Table(t), Mutation::AddSibling(name, v)) => {
            t.insert(name, v);
        }
        (Step::Index(i), toml::Value::Array(a), Mutation::Replace(v)) => a[*i] = v,
        (Step::Index(i), toml::Value::Array(a), Mutation::Remove) => {
            a.remove(*i);
        }
        (Step::Index(_), toml::Value::Array(a), Mutation::AddSibling(_, v)) => a.push(v),
        _ => {}
    }
}

/// A value of the same type as `like`: mostly in a plausible range, so that validation (not
/// only deserialisation) is what refuses it; sometimes at the edges of the type.
fn same_type(like: &toml::Value) -> BoxedStrategy<toml::Value> {
    match like {
        toml::Value::Float(_) => prop_oneof![
            3 => -1e5..1e5f64,
            1 => any::<f64>(),
            1 => prop_oneof![Just(0.0f64), Just(-0.0), Just(1e-9), Just(f64::NAN), Just(f64::INFINITY)],
        ]
        .prop_map(toml::Value::Float)
        .boxed(),
        toml::Value::Integer(_) => prop_oneof![
            3 => -10..10_000i64,
            1 => any::<i64>(),
            1 => prop_oneof![Just(0i64), Just(i64::MAX), Just(i64::MIN), Just(u32::MAX as i64 + 1)],
        ]
        .prop_map(toml::Value::Integer)
        .boxed(),
        toml::Value::String(_) => prop_oneof![
            ".{0,12}",
            prop::sample::select(vec!["sim", "home", "bedside", "shelf", "tokio", "call", ""])
                .prop_map(str::to_string),
        ]
        .prop_map(toml::Value::String)
        .boxed(),
        toml::Value::Boolean(_) => any::<bool>().prop_map(toml::Value::Boolean).boxed(),
        _ => value().boxed(),
    }
}

/// A key of the defaults (its path) and what is done to it.
fn mutation() -> impl Strategy<Value = (Vec<Step>, Mutation)> {
    let all = leaves(&defaults());
    (0..all.len()).prop_flat_map(move |i| {
        let (path, like) = all[i].clone();
        let what = prop_oneof![
            4 => same_type(&like).prop_map(Mutation::Replace),
            2 => value().prop_map(Mutation::Replace),
            1 => Just(Mutation::Remove),
            1 => ("[a-z_]{1,10}", scalar()).prop_map(|(k, v)| Mutation::AddSibling(k, v)),
        ];
        (Just(path), what)
    })
}

proptest! {
    #[test]
    fn any_toml_document_loads_or_is_refused_naming_a_key(
        doc in prop::collection::btree_map(key(), value(), 0..6),
    ) {
        let table: toml::Table = doc.into_iter().collect();
        if let Ok(toml) = toml::to_string(&table) {
            check(&toml);
        }
    }

    #[test]
    fn any_value_for_any_key_of_the_defaults_loads_or_is_refused_naming_a_key(
        (path, mutation) in mutation(),
    ) {
        let mut root = toml::Value::Table(defaults());
        mutate(&mut root, &path, mutation);
        if let toml::Value::Table(mut table) = root {
            // The whole file, complete: the mutation is all that differs from the defaults.
            table.insert("inherit_defaults".into(), toml::Value::Boolean(false));
            if let Ok(toml) = toml::to_string(&table) {
                check(&toml);
            }
        }
    }
}

/// Arbitrary bytes where a file is expected (not TOML at all, invalid UTF-8).
#[test]
fn a_file_that_is_not_toml_is_refused_with_where() {
    for text in [
        "\u{0}\u{1}",
        "[sampler\nperiod_ms = 50",
        "= 1",
        "a = 1\na = 2",
    ] {
        match load(text) {
            Err(e) => assert_names_a_key(text, &e),
            Ok(_) => panic!("accepted {text:?}"),
        }
    }
}
