//! Where each key and value of a YAML document stands (line, column), so that every spec error can point at the
//! text, including the errors serde_yaml reports without a location (missing fields, inside tagged enums).

use std::collections::HashMap;

use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::Marker;

/// A 1-based line and column in the spec file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    pub line: usize,
    pub column: usize,
}

/// Positions by dotted field path (`data.generator.kind`, `control.q.0`).
#[derive(Debug, Default, Clone)]
pub(crate) struct PositionIndex {
    keys: HashMap<String, Location>,
    values: HashMap<String, Location>,
}

enum Frame {
    Map { path: String, key: Option<String> },
    Seq { path: String, index: usize },
}

struct Builder {
    index: PositionIndex,
    stack: Vec<Frame>,
}

fn join(parent: &str, child: &str) -> String {
    if parent.is_empty() {
        child.to_string()
    } else {
        format!("{parent}.{child}")
    }
}

fn location(mark: Marker) -> Location {
    Location { line: mark.line(), column: mark.col() + 1 }
}

impl Builder {
    /// The path of the node that starts now, if it is a value (not a key); records a key when it is one.
    fn node(&mut self, scalar_key: Option<&str>, mark: Marker) -> Option<String> {
        match self.stack.last_mut() {
            None => Some(String::new()),
            Some(Frame::Seq { path, index }) => {
                let p = join(path, &index.to_string());
                *index += 1;
                self.index.values.insert(p.clone(), location(mark));
                Some(p)
            }
            Some(Frame::Map { path, key }) => match key.take() {
                Some(k) => {
                    let p = join(path, &k);
                    self.index.values.insert(p.clone(), location(mark));
                    Some(p)
                }
                None => {
                    // A key: only scalar keys can name a field.
                    let k = scalar_key.unwrap_or("?").to_string();
                    self.index.keys.insert(join(path, &k), location(mark));
                    *key = Some(k);
                    None
                }
            },
        }
    }
}

impl MarkedEventReceiver for Builder {
    fn on_event(&mut self, ev: Event, mark: Marker) {
        match ev {
            Event::Scalar(text, ..) => {
                self.node(Some(&text), mark);
            }
            Event::Alias(_) => {
                self.node(None, mark);
            }
            Event::MappingStart(..) => {
                let path = self.node(None, mark).unwrap_or_default();
                self.stack.push(Frame::Map { path, key: None });
            }
            Event::SequenceStart(..) => {
                let path = self.node(None, mark).unwrap_or_default();
                self.stack.push(Frame::Seq { path, index: 0 });
            }
            Event::MappingEnd | Event::SequenceEnd => {
                self.stack.pop();
            }
            _ => {}
        }
    }
}

impl PositionIndex {
    /// Indexes `text`; a document that does not parse yields an empty index (serde_yaml reports the syntax error).
    pub(crate) fn build(text: &str) -> Self {
        let mut builder = Builder { index: PositionIndex::default(), stack: Vec::new() };
        let _ = Parser::new_from_str(text).load(&mut builder, false);
        builder.index
    }

    /// Where the key of `path` is written.
    pub(crate) fn key(&self, path: &str) -> Option<Location> {
        self.keys.get(path).copied()
    }

    /// Where the value of `path` starts.
    pub(crate) fn value(&self, path: &str) -> Option<Location> {
        self.values.get(path).copied()
    }

    /// The key of `path`, else of its nearest written ancestor; the document start when nothing matches.
    pub(crate) fn nearest_key(&self, path: &str) -> Location {
        let mut p = path;
        loop {
            if let Some(l) = self.key(p) {
                return l;
            }
            match p.rfind('.') {
                Some(i) => p = &p[..i],
                None => return Location { line: 1, column: 1 },
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_values_and_sequence_items_are_located() {
        let text = "name: demo\nplant:\n  kind: grub\n  mass: 5.0\nq: [1, 2]\nitems:\n  - a: 1\n  - b: 2\n";
        let ix = PositionIndex::build(text);
        assert_eq!(ix.key("name"), Some(Location { line: 1, column: 1 }));
        assert_eq!(ix.value("name"), Some(Location { line: 1, column: 7 }));
        assert_eq!(ix.key("plant.mass"), Some(Location { line: 4, column: 3 }));
        assert_eq!(ix.value("plant.mass"), Some(Location { line: 4, column: 9 }));
        assert_eq!(ix.value("q.1"), Some(Location { line: 5, column: 8 }));
        assert_eq!(ix.key("items.1.b"), Some(Location { line: 8, column: 5 }));
        assert_eq!(ix.nearest_key("plant.missing.deeper"), Location { line: 2, column: 1 });
        assert_eq!(ix.nearest_key("absent"), Location { line: 1, column: 1 });
    }
}
