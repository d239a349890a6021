//! Spoken requests end to end: the synthesized corpus (espeak-ng voices, sox pink noise,
//! generated into `target/voice-corpus/`, never committed) through `bedside listen --wav`, and
//! a heard command reaching a running robot: through its API (`bedside listen`), and heard by
//! the run itself (`[voice] listen`). The microphone path is ALSA's, fed from a file by ALSA's
//! `file` plugin (no sound card needed).
//!
//! Needs espeak-ng, sox, libpocketsphinx3 and pocketsphinx-en-us; where one is missing the
//! tests print why and return, except under `BEDSIDE_CI=1` (CI installs them), where they fail.
//! The figures (accuracy per noise level, false accepts per hour, latency, CPU) are
//! `bedside bench voice`'s; these tests hold the corpus to floors.

mod common;

use bedside_voice::corpus::{self, Sample, VOICES};
use bedside_voice::{Command, SpokenItem, Vocabulary};
use common::runtime::{Runtime, TOKEN};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};
use std::time::Duration;

const MODEL: &str = "/usr/share/pocketsphinx/model/en-us/en-us";

/// Whether the programs and the model are here; prints why not (fails under BEDSIDE_CI=1).
fn tools() -> bool {
    let missing = if let Err(e) = corpus::tools_present() {
        Some(e.to_string())
    } else if !Path::new(MODEL).is_dir() {
        Some(format!(
            "{MODEL} is missing (apt-get install pocketsphinx-en-us)"
        ))
    } else if !Path::new("/usr/lib/x86_64-linux-gnu/libpocketsphinx.so.3").exists()
        && !Path::new("/usr/lib/aarch64-linux-gnu/libpocketsphinx.so.3").exists()
    {
        Some("libpocketsphinx3 is not installed".to_string())
    } else {
        None
    };
    match missing {
        None => true,
        Some(why) if std::env::var("BEDSIDE_CI").as_deref() == Ok("1") => {
            panic!("{why}, and BEDSIDE_CI=1 says it must be installed")
        }
        Some(why) => {
            eprintln!("skipped: {why}");
            false
        }
    }
}

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("the target directory")
        .join("voice-corpus")
}

/// The default configuration's grammar, as `bedside listen` builds it.
fn default_vocabulary() -> Vocabulary {
    let settings = bedside::BedsideSettings::load(&[]).expect("the defaults load");
    settings
        .voice
        .vocabulary(&settings.items, &settings.places, &settings.web)
}

/// `bedside listen --dry-run --json` over `samples`; one JSON object per utterance heard.
fn listen(samples: &[&Sample]) -> Vec<Value> {
    let mut command = Process::new(env!("CARGO_BIN_EXE_bedside"));
    command.args(["listen", "--dry-run", "--json"]);
    for s in samples {
        command.arg("--wav").arg(&s.path);
    }
    let out = command.output().expect("bedside listen runs");
    assert!(
        out.status.success(),
        "bedside listen failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("UTF-8")
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect()
}

/// The commands acted on in the recording at `path`.
fn acts(heard: &[Value], path: &Path) -> Vec<String> {
    heard
        .iter()
        .filter(|h| h["source"] == path.display().to_string() && h["heard"] == "act")
        .map(|h| h["command"].as_str().unwrap_or("?").to_string())
        .collect()
}

#[test]
fn the_corpus_at_20_db_is_heard_stop_always_and_nothing_moves_on_other_speech() {
    if !tools() {
        return;
    }
    let vocabulary = default_vocabulary();
    let samples = corpus::generate(&corpus_dir(), &vocabulary, &VOICES[..2], &[Some(20.0)])
        .expect("the corpus is generated");
    let heard = listen(&samples.iter().collect::<Vec<_>>());
    let mut right = 0;
    let mut commands = 0;
    let mut report = Vec::new();
    for s in &samples {
        let acted = acts(&heard, &s.path);
        match &s.expected {
            Some(expected) => {
                commands += 1;
                let want = format!("{expected:?}");
                if acted == [want.clone()] {
                    right += 1;
                } else {
                    report.push(format!("{:?} ({}): {acted:?}", s.words, s.voice));
                }
                if *expected == Command::Stop {
                    assert!(
                        acted.contains(&want),
                        "\"stop\" not heard ({}): {acted:?}",
                        s.voice
                    );
                }
            }
            None => {
                let moving: Vec<_> = acted
                    .iter()
                    .filter(|c| {
                        c.starts_with("Home") || c.starts_with("GoTo") || c.starts_with("Fetch")
                    })
                    .collect();
                assert!(
                    moving.is_empty(),
                    "{:?} ({}) was taken for a moving command: {moving:?}",
                    s.words,
                    s.voice
                );
                // "stop" inside a sentence ("we stopped at home", "the bus will stop at the
                // door") is not a stop: such sentences e-stopped the robot in 22 of 144
                // recordings before stops had to be short utterances of their own.
                if s.words.contains("stop") {
                    assert!(
                        !acted.contains(&format!("{:?}", Command::Stop)),
                        "{:?} ({}) e-stopped the robot",
                        s.words,
                        s.voice
                    );
                }
            }
        }
    }
    // The floor is below the bench's figure (docs/book/src/voice.md: 100 % at 20 dB) so that
    // two misses of one voice do not fail CI; a broken grammar, recogniser or rule loses far
    // more than that.
    assert!(
        right * 100 >= commands * 90,
        "{right}/{commands} commands right at 20 dB; missed: {report:#?}"
    );
}

#[test]
fn a_spoken_fetch_and_stop_reach_a_running_robot_through_its_api() {
    if !tools() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    // The test profile has the default configuration's place names, so `listen` (on the
    // defaults) asks for what this runtime knows.
    let runtime = Runtime::start("", &dir.path().join("missions.db"));
    let corpus = api_corpus();
    let said = |words: &str| {
        corpus
            .iter()
            .find(|s| s.words == words)
            .unwrap_or_else(|| panic!("{words} in the corpus"))
            .path
            .clone()
    };
    let before = runtime.get("/missions").1.as_array().map_or(0, Vec::len);
    let out = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["listen", "--quiet", "--json", "--api", &runtime.base])
        .arg("--wav")
        .arg(said("robot bring me the water"))
        .arg("--wav")
        .arg(said("stop"))
        .env("BEDSIDE__API__TOKEN", TOKEN)
        .output()
        .expect("bedside listen runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let missions = runtime.get("/missions").1;
    let missions = missions.as_array().expect("a list");
    assert_eq!(missions.len(), before + 1, "{text}\n{missions:#?}");
    let fetch = &missions.last().expect("one")["mission"];
    assert_eq!(
        (&fetch["kind"], &fetch["item"], &fetch["from"]),
        (&"fetch".into(), &"water".into(), &"shelf".into()),
        "{text}"
    );
    let status = runtime.get("/status").1;
    assert!(
        status.to_string().contains("voice: stop"),
        "the stop was an e-stop with its reason: {text}\n{status:#}"
    );
    assert_eq!(
        (&status["voice"]["heard"], &status["voice"]["done"]),
        (&"stop".into(), &"done".into()),
        "GET /status shows the last thing heard: {status:#}"
    );
}

#[test]
fn a_wav_in_another_format_is_refused_naming_the_file() {
    if !tools() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("cd.wav");
    let ok = Process::new("sox")
        .args(["-n", "-r", "44100", "-c", "2", "-b", "16"])
        .arg(&path)
        .args(["synth", "0.2", "sine", "440"])
        .status()
        .expect("sox runs");
    assert!(ok.success());
    let out = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["listen", "--dry-run", "--wav"])
        .arg(&path)
        .output()
        .expect("bedside listen runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cd.wav") && err.contains("44100 Hz, 2 channel(s)"),
        "{err}"
    );
}

#[test]
fn an_item_the_recogniser_cannot_hear_is_a_configuration_error_naming_it() {
    if !tools() {
        return;
    }
    let mut profile = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("temp profile");
    std::io::Write::write_all(
        &mut profile,
        b"[[items]]\nname = \"zyxtea\"\nfrom = \"fridge\"\n",
    )
    .expect("write profile");
    let out = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["listen", "--dry-run", "--stdin", "--config"])
        .arg(profile.path())
        .output()
        .expect("bedside listen runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("items[") && err.contains("\"zyxtea\" is not in the recogniser's dictionary"),
        "{err}"
    );
}

/// The one-voice recordings of the water-and-home grammar (`corpus_dir()/api`), generated once
/// for the tests that share them (two generating the same files at once would race).
fn api_corpus() -> &'static [Sample] {
    static CORPUS: std::sync::OnceLock<Vec<Sample>> = std::sync::OnceLock::new();
    CORPUS.get_or_init(generate_api_corpus)
}

fn generate_api_corpus() -> Vec<Sample> {
    let vocabulary = Vocabulary {
        wake_word: "robot".into(),
        items: vec![SpokenItem {
            name: "water".into(),
            from: "shelf".into(),
            to: None,
        }],
        places: vec!["home".into()],
    };
    corpus::generate(
        &corpus_dir().join("api"),
        &vocabulary,
        &VOICES[..1],
        &[None],
    )
    .expect("the corpus is generated")
}

/// The recording of `words` as raw little-endian samples, followed by `silence_s` of silence
/// (so the voice activity detector hears the end of it).
/// "robot bring me the water", then "stop", as one raw recording in `dir` (what an ALSA
/// capture device is fed from): its path.
fn water_then_stop(dir: &Path) -> PathBuf {
    let corpus = api_corpus();
    let infile = dir.join("said.raw");
    let mut audio = raw_said(corpus, "robot bring me the water", 1.5);
    audio.extend(raw_said(corpus, "stop", 1.5));
    std::fs::write(&infile, audio).expect("write the recording");
    infile
}

fn raw_said(corpus: &[Sample], words: &str, silence_s: f64) -> Vec<u8> {
    let sample = corpus
        .iter()
        .find(|s| s.words == words)
        .unwrap_or_else(|| panic!("{words} in the corpus"));
    let mut samples = bedside_voice::audio::read_wav(&sample.path).expect("a corpus WAV");
    samples.extend(std::iter::repeat_n(0i16, (16_000.0 * silence_s) as usize));
    samples.iter().flat_map(|s| s.to_le_bytes()).collect()
}

#[test]
fn a_run_that_listens_on_stdin_queues_a_spoken_fetch_and_e_stops_on_stop() {
    if !tools() {
        return;
    }
    let corpus = api_corpus();
    let dir = tempfile::tempdir().expect("temp dir");
    let profile = common::runtime::merge(
        common::runtime::PROFILE,
        "[voice]\nlisten = \"stdin\"\nspeak = false\n",
    );
    let mut runtime = Runtime::start_fed(
        &profile,
        &dir.path().join("missions.db"),
        Some(TOKEN),
        Stdio::piped(),
        &[],
    );
    let mut stdin = runtime.take_stdin().expect("a piped stdin");
    let before = runtime.get("/missions").1.as_array().map_or(0, Vec::len);
    stdin
        .write_all(&raw_said(corpus, "robot bring me the water", 1.5))
        .expect("the recording goes to the run");
    let missions = runtime.wait_for("/missions", Duration::from_secs(30), |m| {
        m.as_array().is_some_and(|m| m.len() > before)
    });
    let fetch = &missions.as_array().expect("a list")[before]["mission"];
    assert_eq!(
        (&fetch["kind"], &fetch["item"], &fetch["from"]),
        (&"fetch".into(), &"water".into(), &"shelf".into()),
        "{:#?}",
        runtime.output()
    );
    let status = runtime.get("/status").1;
    assert!(
        status["stops"]["estop"].is_null(),
        "no stop yet: {status:#}"
    );
    assert_eq!(
        status["voice"]["heard"], "robot bring me the water",
        "{status:#}"
    );
    stdin
        .write_all(&raw_said(corpus, "stop", 1.5))
        .expect("the recording goes to the run");
    // The e-stop goes out first and the voice's report after it: wait for both.
    let status = runtime.wait_for("/status", Duration::from_secs(30), |s| {
        !s["stops"]["estop"].is_null() && s["voice"]["heard"] == "stop"
    });
    assert!(
        status["stops"]["estop"].to_string().contains("voice: stop"),
        "an e-stop with the voice's reason: {status:#}"
    );
    assert_eq!(
        (&status["voice"]["heard"], &status["voice"]["done"]),
        (&"stop".into(), &"done".into()),
        "{status:#}"
    );
    let output = runtime.output();
    assert!(
        output
            .iter()
            .any(|l| l.starts_with("voice: heard \"stop\"")),
        "the run prints what it heard: {output:#?}"
    );
}

#[test]
fn a_run_that_cannot_open_its_recogniser_says_what_to_install_and_starts_no_robot() {
    let mut profile = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("temp profile");
    write!(
        profile,
        "{}",
        common::runtime::merge(
            common::runtime::PROFILE,
            "[voice]\nlisten = \"stdin\"\nmodel_dir = \"/nonexistent/bedside-model\"\n",
        )
    )
    .expect("write profile");
    let dir = tempfile::tempdir().expect("temp dir");
    let out = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["run", "--serve", "--config"])
        .arg(profile.path())
        .env(
            "BEDSIDE__MISSIONS__DATABASE",
            dir.path().join("missions.db"),
        )
        .env("BEDSIDE__API__TOKEN", TOKEN)
        .stdin(Stdio::null())
        .output()
        .expect("bedside runs");
    let err = String::from_utf8_lossy(&out.stderr);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(69), "{err}\n{text}");
    assert!(
        err.contains("apt-get install") && err.contains("the robot was not started"),
        "{err}"
    );
    assert!(
        !text.contains("bedside: ") && !text.contains("api: listening"),
        "no robot, no API: {text}"
    );
}

/// An ALSA configuration whose only PCM, `corpus`, captures from `infile` (the `file` plugin
/// over a `null` slave: no sound card needed).
fn alsa_config(dir: &Path, infile: &Path) -> PathBuf {
    let path = dir.join("asound.conf");
    std::fs::write(
        &path,
        format!(
            "pcm.corpus {{\n  type file\n  slave.pcm {{ type null }}\n  infile \"{}\"\n  file \"/dev/null\"\n  format \"raw\"\n}}\n",
            infile.display()
        ),
    )
    .expect("write the ALSA configuration");
    path
}

#[test]
fn listen_hears_an_alsa_capture_device() {
    if !tools() || !alsa_present() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let infile = water_then_stop(dir.path());
    let mut child = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["listen", "--dry-run", "--json", "--device", "corpus"])
        .env("ALSA_CONFIG_PATH", alsa_config(dir.path(), &infile))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bedside listen starts");
    // A capture device never ends (past the file, the null slave gives silence): read until
    // both commands are heard, or give up after a bound.
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut acts = Vec::new();
    let mut lines = Vec::new();
    while acts.len() < 2 {
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(line) => {
                let heard: Value = serde_json::from_str(&line).expect("one JSON object a line");
                assert_eq!(heard["source"], "alsa:corpus", "{line}");
                if heard["heard"] == "act" {
                    acts.push(heard["command"].as_str().unwrap_or("?").to_string());
                }
                lines.push(line);
            }
            Err(_) => break,
        }
    }
    let _ = child.kill();
    let out = child.wait_with_output().expect("reaped");
    assert_eq!(
        acts,
        [
            format!(
                "{:?}",
                Command::Fetch {
                    item: "water".into(),
                    from: "shelf".into(),
                    to: Some("bedside".into())
                }
            ),
            format!("{:?}", Command::Stop)
        ],
        "{lines:#?}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_run_that_listens_to_an_alsa_capture_device_queues_a_spoken_fetch_and_e_stops_on_stop() {
    if !tools() || !alsa_present() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let infile = water_then_stop(dir.path());
    let profile = common::runtime::merge(
        common::runtime::PROFILE,
        "[voice]\nlisten = \"microphone\"\ndevice = \"corpus\"\nspeak = false\n",
    );
    let alsa = alsa_config(dir.path(), &infile);
    let runtime = Runtime::start_fed(
        &profile,
        &dir.path().join("missions.db"),
        Some(TOKEN),
        Stdio::null(),
        &[("ALSA_CONFIG_PATH", &alsa)],
    );
    let status = runtime.wait_for("/status", Duration::from_secs(60), |s| {
        !s["stops"]["estop"].is_null()
    });
    assert!(
        status["stops"]["estop"].to_string().contains("voice: stop"),
        "{status:#}\n{:#?}",
        runtime.output()
    );
    let missions = runtime.get("/missions").1;
    let fetches: Vec<_> = missions
        .as_array()
        .expect("a list")
        .iter()
        .filter(|m| m["mission"]["kind"] == "fetch" && m["mission"]["item"] == "water")
        .collect();
    assert_eq!(fetches.len(), 1, "{missions:#}\n{:#?}", runtime.output());
}

/// Whether ALSA's runtime library is here; prints why not (fails under BEDSIDE_CI=1).
fn alsa_present() -> bool {
    if Path::new("/usr/lib/x86_64-linux-gnu/libasound.so.2").exists()
        || Path::new("/usr/lib/aarch64-linux-gnu/libasound.so.2").exists()
    {
        return true;
    }
    assert!(
        std::env::var("BEDSIDE_CI").as_deref() != Ok("1"),
        "libasound2 is not installed, and BEDSIDE_CI=1 says it must be"
    );
    eprintln!("skipped: libasound2 is not installed");
    false
}

#[test]
fn listen_names_an_alsa_device_that_does_not_exist() {
    if !tools() || !alsa_present() {
        return;
    }
    let out = Process::new(env!("CARGO_BIN_EXE_bedside"))
        .args(["listen", "--dry-run", "--device", "bedside_no_such_pcm"])
        .output()
        .expect("bedside listen runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{err}");
    assert!(err.contains("\"bedside_no_such_pcm\""), "{err}");
}
