//! Reading the reasoner's answer robustly: the JSON object may sit in a code fence or in
//! prose, keys and ids may be spelled loosely (`"G8"`, `"g 8"`, `"node g8"`, `"8"` when only
//! `g8` fits, `"STOP"`), the confidence may be a number, a string or a percentage.

use clash_core::Slot;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Answer {
    /// One of the `candidates`.
    pub decision: Slot,
    /// In [0, 1]; 1 when the answer gives none.
    pub confidence: f64,
    pub reason: String,
    /// The whole text (the chain-of-thought).
    pub raw: String,
}

/// Why an answer could not be used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ParseFailure {
    /// No JSON object with a decision, and no `decision: X` in the text.
    NoDecision,
    /// A decision was found, but it names no candidate.
    OutOfSet(String),
}

impl std::fmt::Display for ParseFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParseFailure::NoDecision => write!(f, "no decision in the answer"),
            ParseFailure::OutOfSet(d) => write!(f, "decision {d:?} is not a candidate"),
        }
    }
}

/// Every balanced `{…}` span (outermost first, then later ones), ignoring braces in strings.
fn json_objects(text: &str) -> Vec<serde_json::Value> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'{' {
            let (mut depth, mut in_str, mut esc) = (0usize, false, false);
            let mut end = None;
            for (j, &c) in b.iter().enumerate().skip(i) {
                if in_str {
                    match (esc, c) {
                        (true, _) => esc = false,
                        (false, b'\\') => esc = true,
                        (false, b'"') => in_str = false,
                        _ => {}
                    }
                    continue;
                }
                match c {
                    b'"' => in_str = true,
                    b'{' => depth += 1,
                    b'}' => {
                        depth -= 1;
                        if depth == 0 {
                            end = Some(j);
                            break;
                        }
                    }
                    _ => {}
                }
            }
            if let Some(j) = end {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text[i..=j]) {
                    out.push(v);
                    i = j + 1;
                    continue;
                }
            }
        }
        i += 1;
    }
    out
}

fn key<'a>(
    obj: &'a serde_json::Map<String, serde_json::Value>,
    names: &[&str],
) -> Option<&'a serde_json::Value> {
    obj.iter()
        .find(|(k, _)| {
            let k = k.to_ascii_lowercase().replace(['_', ' ', '-'], "");
            names.iter().any(|n| k == *n)
        })
        .map(|(_, v)| v)
}

fn as_text(v: &serde_json::Value) -> Option<String> {
    match v {
        serde_json::Value::String(s) => Some(s.clone()),
        serde_json::Value::Number(n) => Some(n.to_string()),
        _ => None,
    }
}

fn as_confidence(v: &serde_json::Value) -> Option<f64> {
    let x = match v {
        serde_json::Value::Number(n) => n.as_f64()?,
        serde_json::Value::String(s) => {
            let t = s.trim();
            match t.strip_suffix('%') {
                Some(p) => p.trim().parse::<f64>().ok()? / 100.0,
                None => t.parse::<f64>().ok()?,
            }
        }
        _ => return None,
    };
    // "85" on a 0–100 scale.
    let x = if x > 1.0 && x <= 100.0 { x / 100.0 } else { x };
    x.is_finite().then_some(x.clamp(0.0, 1.0))
}

fn normalise(s: &str) -> String {
    s.to_ascii_lowercase()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect()
}

/// Map a loosely spelled id onto a candidate.
pub fn match_candidate(decision: &str, candidates: &[Slot]) -> Option<Slot> {
    let d = normalise(decision);
    let d = d
        .strip_prefix("node")
        .or_else(|| d.strip_prefix("candidate"))
        .or_else(|| d.strip_prefix("waypoint"))
        .unwrap_or(&d)
        .to_string();
    if let Some(c) = candidates.iter().find(|c| normalise(c.as_str()) == d) {
        return Some(c.clone());
    }
    // A bare number: the one candidate whose digits are that number (`8` → `g8`).
    if !d.is_empty() && d.chars().all(|c| c.is_ascii_digit()) {
        let hits: Vec<&Slot> = candidates
            .iter()
            .filter(|c| {
                c.as_str()
                    .trim_start_matches(|ch: char| !ch.is_ascii_digit())
                    == d
            })
            .collect();
        if hits.len() == 1 {
            return Some(hits[0].clone());
        }
    }
    None
}

/// Parse an answer against the candidate ids (`stop` included when allowed).
pub fn parse_answer(text: &str, candidates: &[Slot]) -> Result<Answer, ParseFailure> {
    let mut found: Option<(String, Option<f64>, String)> = None;
    // The last JSON object with a decision wins (the answer ends with it; examples in the
    // chain-of-thought come earlier).
    for v in json_objects(text).iter().rev() {
        let Some(obj) = v.as_object() else { continue };
        let Some(d) = key(
            obj,
            &["decision", "action", "choice", "answer", "nextnode", "node"],
        )
        .and_then(as_text) else {
            continue;
        };
        let c = key(obj, &["confidence", "conf", "probability", "score"]).and_then(as_confidence);
        let r = key(obj, &["reason", "reasoning", "explanation", "rationale"])
            .and_then(as_text)
            .unwrap_or_default();
        found = Some((d, c, r));
        break;
    }
    if found.is_none() {
        // `decision: g3` / `"decision": "g3"` in prose.
        let lower = text.to_ascii_lowercase();
        if let Some(pos) = lower.rfind("decision") {
            let rest = &text[pos + "decision".len()..];
            let rest = rest.trim_start_matches(|c: char| {
                c == '"' || c == '\'' || c == ':' || c == '*' || c.is_whitespace()
            });
            let word: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
                .collect();
            if !word.is_empty() {
                let conf = lower.rfind("confidence").and_then(|p| {
                    let r = &text[p + "confidence".len()..];
                    let r = r.trim_start_matches(|c: char| {
                        c == '"' || c == ':' || c == '*' || c.is_whitespace()
                    });
                    let num: String = r
                        .chars()
                        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '%')
                        .collect();
                    as_confidence(&serde_json::Value::String(num))
                });
                found = Some((word, conf, String::new()));
            }
        }
    }
    let Some((d, c, reason)) = found else {
        return Err(ParseFailure::NoDecision);
    };
    let decision = match_candidate(&d, candidates).ok_or(ParseFailure::OutOfSet(d))?;
    Ok(Answer {
        decision,
        confidence: c.unwrap_or(1.0),
        reason,
        raw: text.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(ids: &[&str]) -> Vec<Slot> {
        ids.iter().map(|s| s.parse().expect("slot id")).collect()
    }

    #[test]
    fn json_in_fences_prose_and_loose_spellings() {
        let cands = c(&["stop", "g3", "g8", "g12"]);
        let a = parse_answer(
            "Step 1 ... \n```json\n{\"decision\": \"g8\", \"confidence\": 0.7}\n```",
            &cands,
        )
        .expect("fenced");
        assert_eq!((a.decision.as_str(), a.confidence), ("g8", 0.7));
        let a = parse_answer(
            "Example: {\"decision\": \"g1\"}. Final: {\"Decision\": \"G 12\", \"Confidence\": \"85%\", \"reason\": \"a {brace} in text\"}",
            &cands,
        )
        .expect("last object wins");
        assert_eq!((a.decision.as_str(), a.confidence), ("g12", 0.85));
        assert_eq!(a.reason, "a {brace} in text");
        let a =
            parse_answer("{\"action\": \"node g3\", \"confidence\": 90}", &cands).expect("loose");
        assert_eq!((a.decision.as_str(), a.confidence), ("g3", 0.9));
        let a = parse_answer("{\"decision\": 8}", &cands).expect("bare number");
        assert_eq!((a.decision.as_str(), a.confidence), ("g8", 1.0));
        let a = parse_answer(
            "I think we are there. Decision: STOP, confidence: 0.6",
            &cands,
        )
        .expect("prose");
        assert_eq!((a.decision.as_str(), a.confidence), ("stop", 0.6));
    }

    #[test]
    fn garbage_and_out_of_set_answers_are_failures() {
        let cands = c(&["stop", "g3", "g8"]);
        assert_eq!(
            parse_answer("I cannot see anything.", &cands),
            Err(ParseFailure::NoDecision)
        );
        assert_eq!(
            parse_answer("{\"decision\": \"g5\"}", &cands),
            Err(ParseFailure::OutOfSet("g5".into()))
        );
        // `1` matches both g1… no: here no candidate ends in 1, so out of set.
        assert_eq!(
            parse_answer("{\"decision\": \"1\"}", &cands),
            Err(ParseFailure::OutOfSet("1".into()))
        );
        // A bare number names the ghost with exactly those digits, not one containing them.
        let cands = c(&["g18", "g8"]);
        assert_eq!(
            parse_answer("{\"decision\": \"8\"}", &cands).map(|a| a.decision),
            Ok(cands[1].clone())
        );
        assert_eq!(
            parse_answer("{not json", &c(&["g1"])),
            Err(ParseFailure::NoDecision)
        );
    }
}
