//! Which element a parse error is in.
//!
//! urdf-rs reports a missing `<mass>` or an unknown joint type without the
//! link or joint it is in. On an error we cut the document into its
//! top-level elements (a small scanner: tags, comments, processing
//! instructions, CDATA, quoted attributes) and parse each `<link>` and
//! `<joint>` on its own; the first that fails is the one to name.

/// A top-level element of `<robot>`: its tag, its `name` attribute and its text.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Element<'a> {
    pub tag: &'a str,
    pub name: Option<&'a str>,
    pub text: &'a str,
}

/// The document's root start tag (e.g. `<robot name="x" version="1.2">`),
/// and its top-level elements. Best effort: broken XML gives fewer elements.
pub(crate) fn top_level(doc: &str) -> (Option<&str>, Vec<Element<'_>>) {
    let mut out = Vec::new();
    let mut root = None;
    let mut depth = 0usize;
    let mut start: Option<(usize, &str, Option<&str>)> = None;
    let mut i = 0;
    while let Some(off) = doc[i..].find('<') {
        let at = i + off;
        let rest = &doc[at..];
        let skip = |end: &str| rest.find(end).map(|e| at + e + end.len());
        let next = if rest.starts_with("<!--") {
            skip("-->")
        } else if rest.starts_with("<![CDATA[") {
            skip("]]>")
        } else if rest.starts_with("<?") {
            skip("?>")
        } else if rest.starts_with("<!") {
            skip(">")
        } else {
            let Some(end) = tag_end(rest) else { break };
            let tag_text = &rest[..=end];
            let after = at + end + 1;
            if tag_text.starts_with("</") {
                depth = depth.saturating_sub(1);
                if depth == 1
                    && let Some((s, tag, name)) = start.take()
                {
                    out.push(Element {
                        tag,
                        name,
                        text: &doc[s..after],
                    });
                }
            } else {
                let self_closing = tag_text.ends_with("/>");
                let tag = tag_name(tag_text);
                match depth {
                    0 => root = Some(tag_text),
                    1 => {
                        let name = attribute(tag_text, "name");
                        if self_closing {
                            out.push(Element {
                                tag,
                                name,
                                text: tag_text,
                            });
                        } else {
                            start = Some((at, tag, name));
                        }
                    }
                    _ => {}
                }
                if !self_closing {
                    depth += 1;
                }
            }
            Some(after)
        };
        match next {
            Some(n) => i = n,
            None => break,
        }
    }
    (root, out)
}

/// Index of the `>` that ends the tag `s` starts with (quotes respected).
fn tag_end(s: &str) -> Option<usize> {
    let mut quote: Option<char> = None;
    for (k, ch) in s.char_indices() {
        match (quote, ch) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(ch),
            (None, '>') => return Some(k),
            _ => {}
        }
    }
    None
}

fn tag_name(tag: &str) -> &str {
    let body = tag.trim_start_matches('<');
    let end = body
        .find(|c: char| c.is_whitespace() || c == '/' || c == '>')
        .unwrap_or(body.len());
    &body[..end]
}

/// The value of attribute `key` in a start tag.
fn attribute<'a>(tag: &'a str, key: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(pos) = rest.find(key) {
        let before_ok = rest[..pos]
            .chars()
            .next_back()
            .is_some_and(char::is_whitespace);
        let after = rest[pos + key.len()..].trim_start();
        if before_ok && let Some(val) = after.strip_prefix('=') {
            let val = val.trim_start();
            let q = val.chars().next()?;
            if q == '"' || q == '\'' {
                let inner = &val[1..];
                return inner.find(q).map(|e| &inner[..e]);
            }
        }
        rest = &rest[pos + key.len()..];
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_top_level_links_and_joints_only() {
        let doc = r#"<?xml version="1.0"?>
<!-- a <link name="commented"> -->
<robot name="r" version="1.0">
  <link name="a"><inertial><mass value="1"/></inertial></link>
  <link name='b'/>
  <joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint>
  <transmission name="t"><joint name="j"><x>y</x></joint></transmission>
</robot>"#;
        let (root, els) = top_level(doc);
        assert_eq!(root, Some(r#"<robot name="r" version="1.0">"#));
        let names: Vec<_> = els.iter().map(|e| (e.tag, e.name)).collect();
        assert_eq!(
            names,
            vec![
                ("link", Some("a")),
                ("link", Some("b")),
                ("joint", Some("j")),
                ("transmission", Some("t"))
            ]
        );
        assert!(els[0].text.ends_with("</link>"));
        assert_eq!(els[1].text, "<link name='b'/>");
    }

    #[test]
    fn broken_documents_do_not_panic() {
        for doc in [
            "<",
            "<robot",
            "<robot><link name=\"a",
            "</robot></robot>",
            "<!--",
            "<a b='>",
        ] {
            let _ = top_level(doc);
        }
    }
}
