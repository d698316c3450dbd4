//! The grammar's table: phrasings as Whisper writes them, and what each must mean.

use super::*;

/// What a row expects.
#[derive(Debug)]
enum Want {
    Teach(&'static str),
    Correct(&'static str),
    Ask,
    Forget(&'static str),
    ForgetAll,
    Ignore(Ignored),
}

use Want::*;

const TABLE: &[(&str, Want)] = &[
    // Teaching.
    ("This is a cup.", Teach("cup")),
    ("this is an apple", Teach("apple")),
    ("This is cup", Teach("cup")),
    ("It's a knife.", Teach("knife")),
    ("It’s a knife.", Teach("knife")),
    ("It is a knife!", Teach("knife")),
    ("Its a knife", Teach("knife")),
    ("This is my phone.", Teach("phone")),
    ("This is your phone.", Teach("phone")),
    ("This is a coffee mug.", Teach("coffee mug")),
    ("THIS IS A COFFEE MUG", Teach("coffee mug")),
    (" This is the remote control. ", Teach("remote control")),
    ("That's a banana.", Teach("banana")),
    ("That is a spoon", Teach("spoon")),
    ("Um, this is a cup.", Teach("cup")),
    ("Uh, this is, um, a coffee mug.", Teach("coffee mug")),
    ("Okay, so this is a stapler.", Teach("stapler")),
    ("This, uh, is a pen.", Teach("pen")),
    ("This this is a pen.", Teach("pen")),
    ("Well, it's called a whisk.", Teach("whisk")),
    ("This is called a ladle.", Teach("ladle")),
    ("Call it Bob.", Teach("bob")),
    ("Its name is Teddy.", Teach("teddy")),
    ("This one is a lemon.", Teach("lemon")),
    ("Here's a pencil.", Teach("pencil")),
    ("These are my keys.", Teach("keys")),
    ("This is a T-shirt.", Teach("t-shirt")),
    ("This is John's cup.", Teach("john's cup")),
    ("This is a cup, I think.", Teach("cup")),
    ("This is a cup please", Teach("cup")),
    ("I think this is a toothbrush.", Teach("toothbrush")),
    ("This is just a box.", Teach("box")),
    ("[BLANK_AUDIO] This is a cup.", Teach("cup")),
    ("This is a cup. This is a cup.", Teach("cup")),
    ("What is this? It's a cup.", Teach("cup")),
    ("This is a café crème.", Teach("café crème")),
    ("this is 7up", Teach("7up")),
    // Correcting.
    ("No, this is a bottle.", Correct("bottle")),
    ("No this is a bottle", Correct("bottle")),
    ("No. This is a bottle.", Correct("bottle")),
    ("Nope, it's a bottle.", Correct("bottle")),
    ("No, no, it's a water bottle.", Correct("water bottle")),
    ("That's wrong. It's a bottle.", Correct("bottle")),
    ("Wrong, this is a mug.", Correct("mug")),
    ("Actually, it's a mug.", Correct("mug")),
    ("No, a bottle.", Correct("bottle")),
    ("It's not a cup, it's a bottle.", Correct("bottle")),
    ("This isn't a cup. It's a bottle.", Correct("bottle")),
    ("It's not a cup but a bottle.", Correct("bottle")),
    ("It's a bottle, not a cup.", Correct("bottle")),
    ("Um, no, that's a glass.", Correct("glass")),
    // Asking.
    ("What is this?", Ask),
    ("what's this", Ask),
    ("What’s this?", Ask),
    ("Whats this", Ask),
    ("Um, what is this?", Ask),
    ("What is that?", Ask),
    ("What is it?", Ask),
    ("What is, uh, this?", Ask),
    ("Okay, what's this?", Ask),
    ("And what is this?", Ask),
    ("Can you tell me what this is?", Ask),
    ("Do you know what this is?", Ask),
    ("What do you call this?", Ask),
    ("What's this called?", Ask),
    ("What is this thing?", Ask),
    ("What am I holding?", Ask),
    ("Robot, what do you see?", Ask),
    ("Is this a cup?", Ask),
    ("And this?", Ask),
    ("No, what is this?", Ask),
    // Forgetting.
    ("Forget the cup.", Forget("cup")),
    ("Please forget the coffee mug.", Forget("coffee mug")),
    ("Forget about the banana.", Forget("banana")),
    ("Forget the name Bob.", Forget("bob")),
    ("Unlearn spoon", Forget("spoon")),
    ("Forget everything.", ForgetAll),
    ("Forget all the names.", ForgetAll),
    ("Can you forget everything you know?", ForgetAll),
    ("Forget it.", Ignore(Ignored::NoName)),
    ("Forget.", Ignore(Ignored::NoName)),
    ("Forget the cup. This is a mug.", Ignore(Ignored::Ambiguous)),
    // Remarks and noise.
    ("This is great, isn't it?", Ignore(Ignored::NotACommand)),
    ("This is a cup, isn't it?", Ignore(Ignored::Question)),
    ("This is a cup?", Ignore(Ignored::Question)),
    ("This is great.", Ignore(Ignored::NotACommand)),
    ("It's raining.", Ignore(Ignored::NotACommand)),
    ("That's it.", Ignore(Ignored::NotACommand)),
    ("That's right.", Ignore(Ignored::NotACommand)),
    ("It is what it is.", Ignore(Ignored::NotACommand)),
    ("It's a bit heavy.", Ignore(Ignored::NotACommand)),
    ("That's a good idea.", Ignore(Ignored::NotACommand)),
    ("This is really cool.", Ignore(Ignored::NotACommand)),
    ("What is a cup?", Ignore(Ignored::NotACommand)),
    ("What time is it?", Ignore(Ignored::NotACommand)),
    ("Hello robot.", Ignore(Ignored::NotACommand)),
    ("Thank you.", Ignore(Ignored::NotACommand)),
    ("No.", Ignore(Ignored::NotACommand)),
    ("This is not a cup.", Ignore(Ignored::NotACommand)),
    ("Don't forget the milk.", Ignore(Ignored::NotACommand)),
    ("This is my.", Ignore(Ignored::NoName)),
    ("It is.", Ignore(Ignored::NoName)),
    (
        "This is a cup and this is a bottle.",
        Ignore(Ignored::Ambiguous),
    ),
    (
        "This is a cup. That's a bottle.",
        Ignore(Ignored::Ambiguous),
    ),
    ("", Ignore(Ignored::Empty)),
    ("   ", Ignore(Ignored::Empty)),
    ("...", Ignore(Ignored::Empty)),
    ("Um.", Ignore(Ignored::Empty)),
    ("[BLANK_AUDIO]", Ignore(Ignored::Empty)),
    ("(music)", Ignore(Ignored::Empty)),
];

fn matches(got: &Command, want: &Want) -> bool {
    match (got, want) {
        (Command::Teach { name }, Teach(w)) | (Command::Correct { name }, Correct(w)) => {
            name.as_str() == *w
        }
        (Command::Forget { name }, Forget(w)) => name.as_str() == *w,
        (Command::Ask, Ask) | (Command::ForgetAll, ForgetAll) => true,
        (Command::Ignore { reason }, Ignore(w)) => reason == w,
        _ => false,
    }
}

#[test]
fn table_of_phrasings() {
    assert!(TABLE.len() >= 60);
    let failures: Vec<String> = TABLE
        .iter()
        .filter_map(|(text, want)| {
            let got = parse(text);
            (!matches(&got, want)).then(|| format!("{text:?}: want {want:?}, got {got:?}"))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} rows wrong:\n{}",
        failures.len(),
        TABLE.len(),
        failures.join("\n")
    );
}

#[test]
fn enormous_text_is_ignored_unread() {
    let big = "this is a cup ".repeat(80_000);
    assert_eq!(parse(&big), ignore(Ignored::TooLong { bytes: big.len() }));
    assert_eq!(
        parse_bytes(big.as_bytes()),
        ignore(Ignored::TooLong { bytes: big.len() })
    );
    let exactly = "a".repeat(MAX_TEXT_BYTES);
    assert!(matches!(parse(&exactly), Command::Ignore { .. }));
}

#[test]
fn thousand_character_name_is_rejected() {
    let text = format!("This is a {}.", "x".repeat(1000));
    assert_eq!(
        parse(&text),
        ignore(Ignored::NameTooLong {
            chars: 1000,
            words: 1
        })
    );
    let words = format!("This is a {}.", "cup ".repeat(200));
    assert!(matches!(
        parse(&words),
        Command::Teach { .. } | Command::Ignore { .. }
    ));
}

#[test]
fn invalid_utf8_is_decoded_lossily() {
    assert_eq!(
        parse_bytes(b"This is a cup.\xff"),
        Command::Teach {
            name: normalise_name("cup").unwrap()
        }
    );
    assert_eq!(parse_bytes(b"What is this\xc3"), Command::Ask);
    // A broken byte splits a word, like a space would.
    assert_eq!(
        parse_bytes(b"This is a ca\xfffe"),
        Command::Teach {
            name: normalise_name("ca fe").unwrap()
        }
    );
    assert_eq!(parse_bytes(b"\xff\xfe\xfd"), ignore(Ignored::Empty));
    assert_eq!(parse_bytes(b""), ignore(Ignored::Empty));
}

#[test]
fn arbitrary_bytes_never_panic() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for len in 0..2000usize {
        let bytes: Vec<u8> = (0..len % 300)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state & 0xff) as u8
            })
            .collect();
        let _ = parse_bytes(&bytes);
    }
    let _ = parse("(((((((((( [ [ { ,,,,, ... ??? !!!");
    let _ = parse("but but but, but");
}
