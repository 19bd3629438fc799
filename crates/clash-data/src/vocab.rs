//! The instruction vocabulary in R2R-CE's `instruction_vocab` schema.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub const PAD: &str = "<pad>";
pub const UNK: &str = "<unk>";
/// Token ids per instruction, zero-padded (R2R-CE: 200).
pub const MAX_TOKENS: usize = 200;

/// `instruction_vocab` as R2R-CE stores it (`word_list`, `word2idx_dict`, `stoi`, `itos`,
/// `num_vocab`, `UNK_INDEX`, `PAD_INDEX`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vocab {
    pub word_list: Vec<String>,
    pub word2idx_dict: BTreeMap<String, u32>,
    pub stoi: BTreeMap<String, u32>,
    pub itos: Vec<String>,
    pub num_vocab: usize,
    #[serde(rename = "UNK_INDEX")]
    pub unk_index: u32,
    #[serde(rename = "PAD_INDEX")]
    pub pad_index: u32,
}

/// Split text into lower-case words and punctuation marks, as R2R-CE's tokens are.
pub fn tokenize(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    for ch in text.chars() {
        if ch.is_alphanumeric() || ch == '\'' || ch == '-' {
            word.extend(ch.to_lowercase());
        } else {
            if !word.is_empty() {
                out.push(std::mem::take(&mut word));
            }
            if matches!(ch, '.' | ',' | '!' | '?' | ';' | ':' | '"') {
                out.push(ch.to_string());
            }
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out
}

impl Vocab {
    /// A vocabulary of every token in `texts`: `<pad>` = 0, `<unk>` = 1, then sorted words.
    pub fn build<'a>(texts: impl IntoIterator<Item = &'a str>) -> Self {
        let mut words: std::collections::BTreeSet<String> = Default::default();
        for t in texts {
            words.extend(tokenize(t));
        }
        let mut word_list = vec![PAD.to_string(), UNK.to_string()];
        word_list.extend(words);
        let stoi: BTreeMap<String, u32> = word_list
            .iter()
            .enumerate()
            .map(|(i, w)| (w.clone(), i as u32))
            .collect();
        Self {
            num_vocab: word_list.len(),
            word2idx_dict: stoi.clone(),
            stoi,
            itos: word_list.clone(),
            word_list,
            unk_index: 1,
            pad_index: 0,
        }
    }

    /// Token ids of `text`, zero-padded or cut to `MAX_TOKENS`.
    pub fn encode(&self, text: &str) -> Vec<u32> {
        let mut ids: Vec<u32> = tokenize(text)
            .iter()
            .map(|w| self.stoi.get(w).copied().unwrap_or(self.unk_index))
            .collect();
        ids.resize(MAX_TOKENS, self.pad_index);
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokenizes_like_r2r() {
        assert_eq!(
            tokenize("Exit the bedroom and turn left. Walk you're"),
            ["exit", "the", "bedroom", "and", "turn", "left", ".", "walk", "you're"]
        );
    }

    #[test]
    fn encodes_with_padding_and_unknowns() {
        let v = Vocab::build(["Turn left."]);
        let ids = v.encode("Turn right.");
        assert_eq!(ids.len(), MAX_TOKENS);
        assert_eq!(ids[0], v.stoi["turn"]);
        assert_eq!(ids[1], v.unk_index);
        assert_eq!(ids[2], v.stoi["."]);
        assert!(ids[3..].iter().all(|&i| i == 0));
    }
}
