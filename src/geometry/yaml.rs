//! A reader for the subset of YAML that calibration files use: block mappings and sequences by
//! indentation, flow sequences and mappings (possibly over several lines), plain and quoted
//! scalars, comments, the `%YAML:1.0` directive OpenCV writes (which strict YAML parsers reject)
//! and `!!tags` such as `!!opencv-matrix`. Anchors, aliases and multi-line block scalars are not
//! used by these files and are refused with the line number rather than misread.

/// A parsed node with the (1-based) line it started on, for error messages.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Node {
    pub value: Value,
    pub line: usize,
    pub tag: Option<String>,
}

#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Value {
    Null,
    /// A scalar as written; `quoted` scalars are always strings.
    Scalar {
        text: String,
        quoted: bool,
    },
    Seq(Vec<Node>),
    /// Keys in file order.
    Map(Vec<(String, Node)>),
}

impl Node {
    fn new(value: Value, line: usize) -> Self {
        Self {
            value,
            line,
            tag: None,
        }
    }

    /// The value of `key` if this is a mapping that has it.
    pub fn get(&self, key: &str) -> Option<&Node> {
        match &self.value {
            Value::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }
}

struct Line {
    no: usize,
    indent: usize,
    text: String,
}

/// Deepest nesting of collections accepted (calibration files nest three levels): the parser
/// recurses per level, so a hostile file of a few megabytes of `[` must not exhaust the stack.
const MAX_DEPTH: usize = 64;

/// A parse error: line (1-based) and message.
pub(crate) type ParseError = (usize, String);

pub(crate) fn parse(text: &str) -> Result<Node, ParseError> {
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        if raw[..raw.len() - raw.trim_start().len()].contains('\t') {
            return Err((no, "tab used for indentation".into()));
        }
        let stripped = strip_comment(raw);
        let t = stripped.trim_end();
        let content = t.trim_start();
        if content.is_empty() {
            continue;
        }
        if t.starts_with('%') || content == "---" || content == "..." {
            continue;
        }
        if content.starts_with("--- ") {
            return Err((no, "content after the `---` document marker".into()));
        }
        lines.push(Line {
            no,
            indent: t.len() - content.len(),
            text: content.to_string(),
        });
    }
    if lines.is_empty() {
        return Ok(Node::new(Value::Null, 1));
    }
    let mut i = 0;
    let indent = lines[0].indent;
    let node = parse_block(&mut lines, &mut i, indent, 0)?;
    if i < lines.len() {
        return Err((
            lines[i].no,
            format!("unexpected indentation or content: `{}`", lines[i].text),
        ));
    }
    Ok(node)
}

fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut prev_space = true;
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '"' || c == '\'' => quote = Some(c),
            None if c == '#' && prev_space => return &line[..i],
            None => {}
        }
        prev_space = c == ' ' || c == '\t';
    }
    line
}

fn is_seq_item(text: &str) -> bool {
    text == "-" || text.starts_with("- ")
}

fn parse_block(
    lines: &mut [Line],
    i: &mut usize,
    indent: usize,
    depth: usize,
) -> Result<Node, ParseError> {
    let start = lines[*i].no;
    if depth > MAX_DEPTH {
        return Err((start, format!("nested deeper than {MAX_DEPTH} levels")));
    }
    if is_seq_item(&lines[*i].text) {
        let mut items = Vec::new();
        while *i < lines.len() && lines[*i].indent == indent && is_seq_item(&lines[*i].text) {
            let no = lines[*i].no;
            let rest = lines[*i].text[1..].trim_start().to_string();
            if rest.is_empty() {
                *i += 1;
                items.push(nested_or_null(lines, i, indent, no, depth)?);
            } else if split_key(&rest).is_some() && !rest.starts_with(['[', '{', '"', '\'']) {
                // "- key: value": a mapping whose keys line up with the text after "- ".
                let offset = lines[*i].text.len() - rest.len();
                lines[*i].indent = indent + offset;
                lines[*i].text = rest;
                let inner = lines[*i].indent;
                items.push(parse_block(lines, i, inner, depth + 1)?);
            } else {
                items.push(parse_inline(&rest, lines, i, no, depth)?);
            }
        }
        return Ok(Node::new(Value::Seq(items), start));
    }
    let mut entries: Vec<(String, Node)> = Vec::new();
    while *i < lines.len() && lines[*i].indent == indent {
        let no = lines[*i].no;
        let text = lines[*i].text.clone();
        if is_seq_item(&text) {
            return Err((
                no,
                "a sequence item where a `key: value` was expected".into(),
            ));
        }
        let Some((key, rest)) = split_key(&text) else {
            return Err((no, format!("expected `key: value`, found `{text}`")));
        };
        if entries.iter().any(|(k, _)| *k == key) {
            return Err((no, format!("duplicate key `{key}`")));
        }
        let (tag, rest) = take_tag(rest);
        let mut node = if rest.is_empty() {
            *i += 1;
            if *i < lines.len() && lines[*i].indent == indent && is_seq_item(&lines[*i].text) {
                parse_block(lines, i, indent, depth + 1)?
            } else {
                nested_or_null(lines, i, indent, no, depth)?
            }
        } else {
            parse_inline(rest, lines, i, no, depth)?
        };
        if tag.is_some() {
            node.tag = tag;
        }
        entries.push((key, node));
    }
    if *i < lines.len() && lines[*i].indent > indent {
        return Err((
            lines[*i].no,
            format!("unexpected indentation before `{}`", lines[*i].text),
        ));
    }
    Ok(Node::new(Value::Map(entries), start))
}

fn nested_or_null(
    lines: &mut [Line],
    i: &mut usize,
    indent: usize,
    no: usize,
    depth: usize,
) -> Result<Node, ParseError> {
    if *i < lines.len() && lines[*i].indent > indent {
        let inner = lines[*i].indent;
        parse_block(lines, i, inner, depth + 1)
    } else {
        Ok(Node::new(Value::Null, no))
    }
}

/// Splits `key: rest` (or `key:`) outside quotes and brackets.
fn split_key(text: &str) -> Option<(String, &str)> {
    let bytes = text.as_bytes();
    let (key, after) = if bytes[0] == b'"' || bytes[0] == b'\'' {
        let q = bytes[0] as char;
        let end = text[1..].find(q)? + 1;
        let after = text[end + 1..].trim_start();
        (text[1..end].to_string(), after.strip_prefix(':')?)
    } else {
        let pos = text
            .char_indices()
            .find(|&(i, c)| c == ':' && (i + 1 == text.len() || bytes[i + 1] == b' '))?
            .0;
        let key = text[..pos].trim();
        if key.is_empty() || key.starts_with(['[', '{']) {
            return None;
        }
        (key.to_string(), &text[pos + 1..])
    };
    if !(after.is_empty() || after.starts_with(' ')) {
        return None;
    }
    Some((key, after.trim()))
}

fn take_tag(rest: &str) -> (Option<String>, &str) {
    if rest.starts_with('!') {
        let end = rest.find(' ').unwrap_or(rest.len());
        (Some(rest[..end].to_string()), rest[end..].trim_start())
    } else {
        (None, rest)
    }
}

/// A value on the rest of a line; flow collections may continue on the following lines.
fn parse_inline(
    rest: &str,
    lines: &[Line],
    i: &mut usize,
    no: usize,
    depth: usize,
) -> Result<Node, ParseError> {
    let (tag, rest) = take_tag(rest);
    let mut text = rest.to_string();
    *i += 1;
    if text.starts_with(['[', '{']) {
        // Each continuation line is scanned once (not the whole text again per line, which
        // is quadratic in a file of many short lines).
        let mut flow = FlowDepth::default();
        flow.scan(&text);
        while !flow.closed() {
            let Some(next) = lines.get(*i) else {
                return Err((no, "unterminated `[` or `{`".into()));
            };
            text.push(' ');
            text.push_str(&next.text);
            flow.scan(&next.text);
            *i += 1;
        }
    } else if text.starts_with(['|', '>']) {
        return Err((no, "block scalars (`|`, `>`) are not supported here".into()));
    } else if text.starts_with(['&', '*']) {
        return Err((no, "YAML anchors and aliases are not supported here".into()));
    }
    let mut p = Flow {
        s: text.as_bytes(),
        pos: 0,
        line: no,
        depth,
    };
    let mut node = p.value(false)?;
    p.ws();
    if p.pos != p.s.len() {
        return Err((
            no,
            format!("unexpected text after the value: `{}`", &text[p.pos..]),
        ));
    }
    node.tag = tag;
    Ok(node)
}

/// Bracket depth of flow text read so far, outside quotes.
#[derive(Default)]
struct FlowDepth {
    depth: i64,
    quote: Option<char>,
}

impl FlowDepth {
    fn scan(&mut self, text: &str) {
        // Lines are joined with a space, which closes no quote.
        for c in text.chars() {
            match self.quote {
                Some(q) if c == q => self.quote = None,
                Some(_) => {}
                None => match c {
                    '"' | '\'' => self.quote = Some(c),
                    '[' | '{' => self.depth += 1,
                    ']' | '}' => self.depth -= 1,
                    _ => {}
                },
            }
        }
    }

    fn closed(&self) -> bool {
        self.depth <= 0
    }
}

struct Flow<'a> {
    s: &'a [u8],
    pos: usize,
    line: usize,
    /// Collections open around the current value (block levels included).
    depth: usize,
}

impl Flow<'_> {
    fn ws(&mut self) {
        while self.pos < self.s.len() && self.s[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn err(&self, msg: &str) -> ParseError {
        (self.line, msg.to_string())
    }

    fn value(&mut self, in_flow: bool) -> Result<Node, ParseError> {
        self.ws();
        let line = self.line;
        if matches!(self.s.get(self.pos), Some(b'[' | b'{')) {
            if self.depth >= MAX_DEPTH {
                return Err(self.err(&format!("nested deeper than {MAX_DEPTH} levels")));
            }
            self.depth += 1;
            let node = self.collection(line);
            self.depth -= 1;
            return node;
        }
        self.scalar(in_flow, line)
    }

    /// A `[...]` or `{...}` at the current position.
    fn collection(&mut self, line: usize) -> Result<Node, ParseError> {
        match self.s.get(self.pos) {
            Some(b'[') => {
                self.pos += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b']') => {
                            self.pos += 1;
                            break;
                        }
                        None => return Err(self.err("unterminated `[`")),
                        _ => {}
                    }
                    items.push(self.value(true)?);
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b',') => self.pos += 1,
                        Some(b']') => {}
                        _ => return Err(self.err("expected `,` or `]` in a list")),
                    }
                }
                Ok(Node::new(Value::Seq(items), line))
            }
            Some(b'{') => {
                self.pos += 1;
                let mut entries: Vec<(String, Node)> = Vec::new();
                loop {
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b'}') => {
                            self.pos += 1;
                            break;
                        }
                        None => return Err(self.err("unterminated `{`")),
                        _ => {}
                    }
                    let key = match self.value(true)?.value {
                        Value::Scalar { text, .. } => text,
                        _ => return Err(self.err("a mapping key must be a scalar")),
                    };
                    self.ws();
                    if self.s.get(self.pos) != Some(&b':') {
                        return Err(self.err(&format!("expected `:` after key `{key}`")));
                    }
                    self.pos += 1;
                    let v = self.value(true)?;
                    entries.push((key, v));
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b',') => self.pos += 1,
                        Some(b'}') => {}
                        _ => return Err(self.err("expected `,` or `}` in a mapping")),
                    }
                }
                Ok(Node::new(Value::Map(entries), line))
            }
            _ => Err(self.err("expected `[` or `{`")),
        }
    }

    /// A quoted or plain scalar at the current position.
    fn scalar(&mut self, in_flow: bool, line: usize) -> Result<Node, ParseError> {
        match self.s.get(self.pos) {
            Some(&q @ (b'"' | b'\'')) => {
                self.pos += 1;
                let mut out = Vec::new();
                loop {
                    match self.s.get(self.pos) {
                        None => return Err(self.err("unterminated quoted string")),
                        Some(&c) if c == q => {
                            // '' inside single quotes is an escaped quote.
                            if q == b'\'' && self.s.get(self.pos + 1) == Some(&b'\'') {
                                out.push(b'\'');
                                self.pos += 2;
                                continue;
                            }
                            self.pos += 1;
                            break;
                        }
                        Some(b'\\') if q == b'"' => {
                            let c = *self
                                .s
                                .get(self.pos + 1)
                                .ok_or_else(|| self.err("unterminated escape"))?;
                            out.push(match c {
                                b'n' => b'\n',
                                b't' => b'\t',
                                other => other,
                            });
                            self.pos += 2;
                        }
                        Some(&c) => {
                            out.push(c);
                            self.pos += 1;
                        }
                    }
                }
                let text = String::from_utf8(out).map_err(|_| self.err("invalid UTF-8"))?;
                Ok(Node::new(Value::Scalar { text, quoted: true }, line))
            }
            _ => {
                let start = self.pos;
                while let Some(&c) = self.s.get(self.pos) {
                    let flow_end = in_flow
                        && (c == b','
                            || c == b']'
                            || c == b'}'
                            || (c == b':' && self.colon_ends()));
                    if flow_end {
                        break;
                    }
                    self.pos += 1;
                }
                let text = std::str::from_utf8(&self.s[start..self.pos])
                    .map_err(|_| self.err("invalid UTF-8"))?
                    .trim()
                    .to_string();
                if text.is_empty() || text == "~" || text == "null" {
                    return Ok(Node::new(Value::Null, line));
                }
                Ok(Node::new(
                    Value::Scalar {
                        text,
                        quoted: false,
                    },
                    line,
                ))
            }
        }
    }

    fn colon_ends(&self) -> bool {
        matches!(
            self.s.get(self.pos + 1),
            None | Some(b' ' | b',' | b'}' | b']')
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(n: &Node) -> &str {
        match &n.value {
            Value::Scalar { text, .. } => text,
            other => panic!("not a scalar: {other:?}"),
        }
    }

    #[test]
    fn opencv_layout() {
        let doc =
            "%YAML:1.0\n---\nimage_width: 640\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   \
                   cols: 1\n   dt: d\n   data: [ 1., 2.,\n       3. ]\nname: \"a # b\" # note\n";
        let n = parse(doc).unwrap();
        assert_eq!(scalar(n.get("image_width").unwrap()), "640");
        let m = n.get("camera_matrix").unwrap();
        assert_eq!(m.tag.as_deref(), Some("!!opencv-matrix"));
        match &m.get("data").unwrap().value {
            Value::Seq(v) => {
                assert_eq!(v.iter().map(scalar).collect::<Vec<_>>(), ["1.", "2.", "3."])
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(scalar(n.get("name").unwrap()), "a # b");
    }

    #[test]
    fn block_sequences_and_flow_maps() {
        let doc = "a:\n- 1\n- 2\nb:\n  - {x: 1, y: [2, 3]}\n  - k: v\n    j: w\n";
        let n = parse(doc).unwrap();
        match &n.get("a").unwrap().value {
            Value::Seq(v) => assert_eq!(v.len(), 2),
            other => panic!("{other:?}"),
        }
        match &n.get("b").unwrap().value {
            Value::Seq(v) => {
                assert_eq!(scalar(v[0].get("x").unwrap()), "1");
                assert_eq!(scalar(v[1].get("j").unwrap()), "w");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn deep_nesting_is_refused_not_recursed() {
        // Far deeper than any stack would take if each level recursed.
        let flow = format!("a: {}{}\n", "[".repeat(1 << 20), "]".repeat(1 << 20));
        assert!(parse(&flow).unwrap_err().1.contains("nested deeper"));
        let block: String = (0..200)
            .map(|i| format!("{}k{i}:\n", " ".repeat(i)))
            .collect();
        assert!(parse(&block).unwrap_err().1.contains("nested deeper"));
        // Sixty levels are fine.
        let ok = format!("a: {}{}\n", "[".repeat(60), "]".repeat(60));
        assert!(parse(&ok).is_ok());
    }

    #[test]
    fn a_flow_list_over_many_lines() {
        let doc = format!("a: [\n{}]\n", "  1,\n".repeat(1000));
        match &parse(&doc).unwrap().get("a").unwrap().value {
            Value::Seq(v) => assert_eq!(v.len(), 1000),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn errors_name_the_line() {
        assert_eq!(parse("a: 1\n  b: 2\n").unwrap_err().0, 2);
        assert_eq!(parse("a: [1, 2\n").unwrap_err().0, 1);
        assert_eq!(parse("a: 1\na: 2\n").unwrap_err().0, 2);
        assert_eq!(parse("a: 1\njunk\n").unwrap_err().0, 2);
    }
}
