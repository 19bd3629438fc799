//! A template speaker that writes R2R-style instructions for a path.
//!
//! A path is read as a sequence of events in walking order: leaving the start room, turns at
//! path corners, entering rooms, passing objects, and the stop landmark. Each event kind has
//! at least ten phrasings; the three instructions of a path pick different phrasings and
//! different subsets of the events, as three human annotators would.

use crate::scene::RoomType;
use rand::seq::SliceRandom;
use rand::Rng;

/// A thing that happens along a path, in walking order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The agent must first turn around (the path starts behind it).
    TurnAround,
    /// Leave the start room.
    Exit(RoomType),
    /// A turn at a path corner; `left` when counter-clockwise.
    Turn { left: bool, sharp: bool },
    /// Enter a room.
    Enter(RoomType),
    /// Pass an object ("red sofa").
    Pass(String),
    /// Keep going straight for a while.
    Straight,
    /// Stop at the landmark, in a room.
    Stop { landmark: String, room: RoomType },
}

const TURN_AROUND: &[&str] = &[
    "Turn around",
    "Turn around and face the other way",
    "Spin around",
    "Turn all the way around",
    "Face the opposite direction",
    "Turn to face behind you",
    "Do a u-turn",
    "Turn back around",
    "Turn so you are facing the other way",
    "Make a full turn around",
];
const EXIT: &[&str] = &[
    "Exit the {r}",
    "Walk out of the {r}",
    "Leave the {r}",
    "Go out of the {r}",
    "Head out of the {r}",
    "Step out of the {r}",
    "Walk out the door of the {r}",
    "Get out of the {r}",
    "Move out of the {r}",
    "Exit the {r} you are in",
    "Walk through the doorway out of the {r}",
];
const TURN: &[&str] = &[
    "turn {d}",
    "make a {d}",
    "take a {d}",
    "turn to your {d}",
    "make a {d} turn",
    "take a {d} turn",
    "go {d}",
    "veer {d}",
    "hang a {d}",
    "bear {d}",
    "head {d}",
];
const SHARP_TURN: &[&str] = &[
    "take a sharp {d}",
    "make a sharp {d} turn",
    "turn sharply to the {d}",
    "turn hard {d}",
    "make a hard {d}",
    "do a sharp {d}",
    "take a hard {d} turn",
    "swing sharply {d}",
    "turn a sharp {d}",
    "cut sharply to the {d}",
];
const ENTER: &[&str] = &[
    "walk into the {r}",
    "enter the {r}",
    "go into the {r}",
    "head into the {r}",
    "step into the {r}",
    "continue into the {r}",
    "walk through to the {r}",
    "move into the {r}",
    "proceed into the {r}",
    "make your way into the {r}",
    "go through the doorway into the {r}",
];
const PASS: &[&str] = &[
    "walk past the {o}",
    "go past the {o}",
    "pass the {o}",
    "walk by the {o}",
    "continue past the {o}",
    "move past the {o}",
    "head past the {o}",
    "keep going past the {o}",
    "walk alongside the {o}",
    "pass by the {o}",
    "go by the {o}",
];
const STRAIGHT: &[&str] = &[
    "walk straight",
    "go straight ahead",
    "continue straight",
    "keep walking forward",
    "walk forward",
    "keep going straight",
    "head straight",
    "go forward",
    "continue forward",
    "walk straight ahead",
];
const STOP: &[&str] = &[
    "Stop next to the {o}",
    "Wait by the {o}",
    "Stop in front of the {o}",
    "Stop near the {o}",
    "Wait next to the {o}",
    "Stand by the {o}",
    "Stop when you reach the {o}",
    "Stop beside the {o}",
    "Wait near the {o} in the {r}",
    "Stop by the {o} in the {r}",
    "You are done when you reach the {o}",
    "Stop once you get to the {o}",
];
const JOIN: &[&str] = &[" and ", ", then ", ". Then ", ". ", ", ", " and then "];

/// Every template family, for tests and documentation.
pub fn template_families() -> Vec<(&'static str, &'static [&'static str])> {
    vec![
        ("turn_around", TURN_AROUND),
        ("exit", EXIT),
        ("turn", TURN),
        ("sharp_turn", SHARP_TURN),
        ("enter", ENTER),
        ("pass", PASS),
        ("straight", STRAIGHT),
        ("stop", STOP),
    ]
}

fn fill(t: &str, room: Option<RoomType>, obj: Option<&str>, dir: Option<bool>) -> String {
    let mut s = t.to_string();
    if let Some(r) = room {
        s = s.replace("{r}", r.words());
    }
    if let Some(o) = obj {
        s = s.replace("{o}", o);
    }
    if let Some(left) = dir {
        s = s.replace("{d}", if left { "left" } else { "right" });
    }
    s
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

/// Write one instruction for `events`. `detail` in [0, 1] is the share of optional events
/// (passes, straights, middle rooms) kept.
pub fn speak(events: &[Event], detail: f64, rng: &mut impl Rng) -> String {
    let mut phrases: Vec<String> = Vec::new();
    let last_enter = events.iter().rposition(|e| matches!(e, Event::Enter(_)));
    for (i, e) in events.iter().enumerate() {
        let keep_optional = rng.gen_bool(detail.clamp(0.0, 1.0));
        let pick = |list: &[&'static str], rng: &mut dyn rand::RngCore| -> &'static str {
            list.choose(rng).copied().unwrap_or("")
        };
        let phrase = match e {
            Event::TurnAround => Some(pick(TURN_AROUND, rng).to_string()),
            Event::Exit(r) => Some(fill(pick(EXIT, rng), Some(*r), None, None)),
            Event::Turn { left, sharp } => Some(fill(
                pick(if *sharp { SHARP_TURN } else { TURN }, rng),
                None,
                None,
                Some(*left),
            )),
            Event::Enter(r) => (Some(i) == last_enter || keep_optional)
                .then(|| fill(pick(ENTER, rng), Some(*r), None, None)),
            Event::Pass(o) => keep_optional.then(|| fill(pick(PASS, rng), None, Some(o), None)),
            Event::Straight => keep_optional.then(|| pick(STRAIGHT, rng).to_string()),
            Event::Stop { landmark, room } => {
                Some(fill(pick(STOP, rng), Some(*room), Some(landmark), None))
            }
        };
        if let Some(p) = phrase {
            phrases.push(p);
        }
    }
    // Join phrases into sentences; a sentence starts with a capital and ends with a period.
    let mut text = String::new();
    for (i, p) in phrases.iter().enumerate() {
        if i == 0 {
            text.push_str(&capitalise(p));
            continue;
        }
        let is_last = i + 1 == phrases.len();
        let join = if is_last {
            ". "
        } else {
            JOIN.choose(rng).copied().unwrap_or(". ")
        };
        text.push_str(join);
        if join.ends_with(". ") {
            text.push_str(&capitalise(p));
        } else {
            text.push_str(&p[..1].to_lowercase());
            text.push_str(&p[1..]);
        }
    }
    text.push('.');
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_family_has_ten_templates() {
        for (name, list) in template_families() {
            assert!(list.len() >= 10, "{name} has {} templates", list.len());
        }
    }

    #[test]
    fn speaks_rooms_turns_and_landmark() {
        let events = vec![
            Event::Exit(RoomType::Bedroom),
            Event::Turn {
                left: true,
                sharp: false,
            },
            Event::Enter(RoomType::Kitchen),
            Event::Stop {
                landmark: "white fridge".into(),
                room: RoomType::Kitchen,
            },
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let t = speak(&events, 1.0, &mut rng);
        assert!(
            t.contains("bedroom")
                && t.contains("left")
                && t.contains("kitchen")
                && t.contains("white fridge"),
            "{t}"
        );
        assert!(
            t.ends_with('.') && t.chars().next().is_some_and(|c| c.is_uppercase()),
            "{t}"
        );
    }
}
