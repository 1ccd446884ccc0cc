//! Checkpoints through the command line, as a user meets them: `gprl run --inprocess`
//! writes `checkpoint.bin` every `run.checkpoint_every` updates, and `gprl run --resume DIR`
//! continues from it. A damaged checkpoint is refused (exit 2, the file named) and left as
//! it was; a resumed run learns exactly what an uninterrupted one learns, whether its first
//! part stopped at a target or was killed; a write that fails keeps the previous checkpoint.

mod common;

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use gprl_rl::algorithms::tabular_q::TabularQ;
use gprl_wire::checkpoint::{self, LearnerCheckpoint};

use common::{parameters, Launch, Scratch, GPRL};

/// Tabular Q on the paper's mountain car: a few milliseconds per episode, a checkpoint of
/// about 6 kB.
const TABULAR: &str = "[run]\nenv = \"mountain-car-paper\"\nalgorithm = \"tabular-q\"\n\
                       seed = 5\nworkers = 2\nepisodes = 16\ncheckpoint_every = 4\n\
                       [evaluation]\nepisodes = 2\n";

/// GP Q-learning on gym's mountain car: the checkpoint carries the whole online GP.
const GP_Q: &str = "[run]\nenv = \"mountain-car\"\nalgorithm = \"gp-q\"\nseed = 2\n\
                    workers = 2\nepisodes = 6\ncheckpoint_every = 2\n\
                    [evaluation]\nepisodes = 2\n";

/// GP-REINFORCE on the pole, keeping its GP across gradient steps (so the checkpoint
/// carries the GP and the policy).
const GP_REINFORCE: &str = "[run]\nenv = \"pole\"\nalgorithm = \"gp-reinforce\"\nseed = 4\n\
                            workers = 2\nsteps = 8\ncheckpoint_every = 2\n\
                            [algorithm]\nkeep_gp = true\n[evaluation]\nepisodes = 5\n";

fn gprl(args: &[&str]) -> Output {
    Command::new(GPRL).args(args).output().expect("start gprl")
}

fn utf8(path: &Path) -> &str {
    path.to_str().expect("temp paths are UTF-8")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// `gprl run PRESET --inprocess --out OUT EXTRA…`, which must succeed.
fn run_to_completion(preset: &str, out: &Path, extra: &[&str]) {
    let mut args = vec!["run", preset, "--inprocess", "--out", utf8(out)];
    args.extend_from_slice(extra);
    let output = gprl(&args);
    assert!(output.status.success(), "{args:?}: {}", stderr(&output));
}

/// `gprl run --resume DIR --inprocess EXTRA…`.
fn resume(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", "--resume", utf8(dir), "--inprocess"];
    args.extend_from_slice(extra);
    gprl(&args)
}

/// Every file of a directory with its bytes.
fn contents(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(dir)
        .expect("read run dir")
        .flatten()
        .map(|entry| {
            (
                entry.path(),
                std::fs::read(entry.path()).expect("read file"),
            )
        })
        .collect()
}

/// metrics.csv without its wall-clock column (the only one that may differ between runs).
fn metrics_without_wall_clock(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    text.lines()
        .map(|line| {
            let mut fields: Vec<&str> = line.split(',').collect();
            fields.remove(3);
            fields.join(",")
        })
        .collect()
}

/// Damage a finished run's checkpoint with `damage`; `--resume` must refuse it with exit 2
/// and an error naming the file, and leave every file of the run as it found it.
fn refused_untouched(scratch: &Scratch, name: &str, damage: impl Fn(&mut Vec<u8>)) {
    let preset = scratch.preset("tabular", TABULAR);
    let out = scratch.path(name);
    run_to_completion(&preset, &out, &["--episodes", "8"]);
    let file = out.join("checkpoint.bin");
    let mut bytes = std::fs::read(&file).expect("checkpoint");
    damage(&mut bytes);
    std::fs::write(&file, &bytes).expect("write the damaged checkpoint");
    let before = contents(&out);

    let output = resume(&out, &["--episodes", "16"]);

    assert_eq!(output.status.code(), Some(2), "{name}: {}", stderr(&output));
    let message = stderr(&output);
    assert!(
        message.contains(utf8(&file)),
        "{name}: the error does not name the file: {message}"
    );
    assert_eq!(
        message.trim().lines().count(),
        1,
        "{name}: one line: {message}"
    );
    assert!(
        contents(&out) == before,
        "{name}: the refused resume changed the run's files"
    );
}

#[test]
fn a_checkpoint_truncated_by_one_byte_is_refused_and_left_as_it_is() {
    let scratch = Scratch::new("ckpt-truncated");
    refused_untouched(&scratch, "truncated", |bytes| {
        bytes.pop();
    });
}

#[test]
fn a_checkpoint_with_one_flipped_byte_is_refused_and_left_as_it_is() {
    let scratch = Scratch::new("ckpt-flipped");
    // The magic, the format version, the body length, the checksum, and the body (its
    // first, a middle and its last byte).
    for position in [0, 8, 12, 20, 24, 3000, usize::MAX] {
        refused_untouched(&scratch, &format!("flipped-{position}"), |bytes| {
            let at = position.min(bytes.len() - 1);
            bytes[at] ^= 0x04;
        });
    }
}

/// Run `preset` to `target` in one go, and again stopped at `first` and resumed to
/// `target`: the same parameters, bit for bit, and the same metrics rows.
fn stopped_and_resumed_matches_uninterrupted(
    scratch: &Scratch,
    preset: &str,
    name: &str,
    target: &str,
    first: &str,
    last: &str,
) {
    let preset = scratch.preset(name, preset);
    let whole = scratch.path(&format!("{name}-whole"));
    run_to_completion(&preset, &whole, &[target, last]);
    let parts = scratch.path(&format!("{name}-parts"));
    run_to_completion(&preset, &parts, &[target, first]);
    assert_ne!(
        parameters(&parts),
        parameters(&whole),
        "{name}: the second part must learn something"
    );

    let output = resume(&parts, &[target, last]);
    assert!(output.status.success(), "{name}: {}", stderr(&output));

    assert_eq!(parameters(&parts), parameters(&whole), "{name}");
    assert_eq!(
        metrics_without_wall_clock(&parts),
        metrics_without_wall_clock(&whole),
        "{name}"
    );
}

#[test]
fn resuming_a_stopped_run_learns_what_an_uninterrupted_run_learns() {
    let scratch = Scratch::new("ckpt-stopped");
    stopped_and_resumed_matches_uninterrupted(
        &scratch,
        TABULAR,
        "tabular",
        "--episodes",
        "6",
        "16",
    );
    stopped_and_resumed_matches_uninterrupted(&scratch, GP_Q, "gp-q", "--episodes", "3", "6");
    stopped_and_resumed_matches_uninterrupted(
        &scratch,
        GP_REINFORCE,
        "gp-reinforce",
        "--steps",
        "3",
        "8",
    );
}

#[test]
fn a_checkpoint_larger_than_a_mebibyte_resumes() {
    // A GP of some 550 basis vectors: its checkpoint (two m × m matrices) is over 2 MB,
    // past the smallest decode limit.
    let scratch = Scratch::new("ckpt-large");
    let out = scratch.path("large");
    let settings = [
        "--episodes",
        "20",
        "--set",
        "algorithm.budget=600",
        "--set",
        "algorithm.novelty_tol=0.0005",
        "--set",
        "evaluation.every=0",
        "--set",
        "evaluation.episodes=2",
    ];
    run_to_completion("mc-gp-q", &out, &settings);
    let size = std::fs::metadata(out.join("checkpoint.bin"))
        .expect("a checkpoint")
        .len();
    assert!(size > 1 << 20, "the checkpoint is only {size} bytes");
    let output = resume(&out, &["--episodes", "21"]);
    assert!(output.status.success(), "{}", stderr(&output));
}

/// The updates a tabular run's checkpoint records.
fn checkpointed_updates(dir: &Path) -> u64 {
    let state: LearnerCheckpoint<TabularQ> =
        checkpoint::load(&dir.join("checkpoint.bin")).expect("a good checkpoint");
    state.stats.updates
}

#[test]
fn resuming_a_killed_run_learns_what_an_uninterrupted_run_learns() {
    let scratch = Scratch::new("ckpt-killed");
    let preset = scratch.preset("tabular", TABULAR);
    let killed = scratch.path("killed");
    // A run that would take minutes, checkpointing every 25 episodes.
    let launch = Launch::start(
        &preset,
        &killed,
        &[
            "--inprocess",
            "--episodes",
            "100000000",
            "--set",
            "run.checkpoint_every=25",
        ],
    );
    // Kill it once it has replaced its first checkpoint with a later one.
    let deadline = Instant::now() + Duration::from_secs(60);
    let file = killed.join("checkpoint.bin");
    while !(file.is_file() && checkpointed_updates(&killed) >= 50) {
        assert!(Instant::now() < deadline, "no second checkpoint in 60 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    launch.signal(libc::SIGKILL);
    let (status, _) = launch.finish(Duration::from_secs(10));
    assert!(!status.success(), "the run was killed, not finished");

    // Continue 30 episodes past the checkpoint, and compare with a run that goes there at
    // once.
    let target = (checkpointed_updates(&killed) + 30).to_string();
    let output = resume(&killed, &["--episodes", &target]);
    assert!(output.status.success(), "{}", stderr(&output));
    let whole = scratch.path("whole");
    run_to_completion(&preset, &whole, &["--episodes", &target]);
    assert_eq!(parameters(&killed), parameters(&whole));
    assert_eq!(
        metrics_without_wall_clock(&killed),
        metrics_without_wall_clock(&whole)
    );
}

#[test]
fn a_checkpoint_write_that_fails_keeps_the_previous_good_checkpoint() {
    let scratch = Scratch::new("ckpt-write");
    let preset = scratch.preset("tabular", TABULAR);
    let out = scratch.path("run");
    run_to_completion(&preset, &out, &["--episodes", "8"]);
    let file = out.join("checkpoint.bin");
    let good = std::fs::read(&file).expect("checkpoint");
    assert!(
        good.len() > 4096,
        "the checkpoint must outgrow the limit below"
    );

    // Resume with files capped at 4 kB: config.toml and metrics.csv fit, the next
    // checkpoint (about 6 kB) fails part-way with EFBIG, as on a full disk.
    let mut command = Command::new(GPRL);
    command.args([
        "run",
        "--resume",
        utf8(&out),
        "--inprocess",
        "--episodes",
        "16",
    ]);
    // SAFETY: setrlimit and signal are async-signal-safe and touch only the child.
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: 4096,
                rlim_max: 4096,
            };
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let output = command.output().expect("start gprl");

    assert_eq!(output.status.code(), Some(1), "{}", stderr(&output));
    assert!(
        stderr(&output).contains(utf8(&file)),
        "the error does not name the checkpoint: {}",
        stderr(&output)
    );
    assert_eq!(
        std::fs::read(&file).expect("checkpoint"),
        good,
        "the failed write replaced the good checkpoint"
    );
    assert!(
        !out.join("checkpoint.bin.tmp").exists(),
        "the failed write left its temporary file"
    );

    // The kept checkpoint is a good one: resuming from it learns what an uninterrupted
    // run learns.
    let output = resume(&out, &["--episodes", "16"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let whole = scratch.path("whole");
    run_to_completion(&preset, &whole, &["--episodes", "16"]);
    assert_eq!(parameters(&out), parameters(&whole));
}

#[test]
fn a_resume_that_would_change_the_learner_is_refused_naming_the_key() {
    let scratch = Scratch::new("ckpt-resume-set");
    let preset = scratch.preset("tabular", TABULAR);
    let out = scratch.path("run");
    run_to_completion(&preset, &out, &["--episodes", "8"]);
    let before = contents(&out);
    // The checkpoint's learner was built with the run's algorithm and environment
    // configuration: a resume cannot change them, by `--set` or by `--config`.
    let config = scratch.path("other.toml");
    std::fs::write(&config, "[env]\nmax_steps = 300\n").expect("write config");
    for (extra, key) in [
        (
            &["--set", "algorithm.learning_rate=0.9"][..],
            "`algorithm.learning_rate`",
        ),
        (
            &["--set", "algorithm.epsilon=0.5"][..],
            "`algorithm.epsilon`",
        ),
        (&["--config", utf8(&config)][..], "`env.max_steps`"),
    ] {
        let output = resume(&out, &[&["--episodes", "16"][..], extra].concat());
        let message = stderr(&output);
        assert_eq!(output.status.code(), Some(2), "{extra:?}: {message}");
        assert!(
            message.contains(key) && message.contains("cannot change when a run is resumed"),
            "{extra:?}: {message}"
        );
        assert_eq!(message.trim().lines().count(), 1, "one line: {message}");
        assert!(
            contents(&out) == before,
            "{extra:?} changed the run's files"
        );
    }
    // The target and the evaluation may change.
    let output = resume(
        &out,
        &["--episodes", "12", "--set", "evaluation.episodes=3"],
    );
    assert!(output.status.success(), "{}", stderr(&output));
    let summary = common::summary(&out);
    assert_eq!(summary["episodes"], 12);
    assert_eq!(summary["eval_episodes"], 3);
}

/// `gprl value-map` on the run in `dir`: a small grid, one trajectory.
fn value_map(dir: &Path) -> Output {
    gprl(&["value-map", utf8(dir), "--grid", "4", "--trajectories", "1"])
}

#[test]
fn value_map_refuses_a_hostile_checkpoint_with_one_line_and_exit_2() {
    use gprl_rl::algorithms::gp_q::GpQ;
    let scratch = Scratch::new("ckpt-value-map");
    let preset = scratch.preset("gp-q", GP_Q);
    let out = scratch.path("run");
    run_to_completion(&preset, &out, &["--episodes", "3"]);
    let file = out.join("checkpoint.bin");
    let good = std::fs::read(&file).expect("checkpoint");
    let drawn = value_map(&out);
    assert!(drawn.status.success(), "{}", stderr(&drawn));

    // A body that decodes, with a valid CRC, whose counters disagree with its learner.
    let mut state: LearnerCheckpoint<GpQ> = checkpoint::load(&file).expect("a good checkpoint");
    state.stats.basis_size += 1;
    std::fs::write(&file, checkpoint::encode(&state).expect("encode")).expect("write");
    let refused = value_map(&out);
    let message = stderr(&refused);
    assert_eq!(refused.status.code(), Some(2), "{message}");
    assert!(
        message.contains(utf8(&file)) && message.contains("holds an invalid learner"),
        "{message}"
    );
    assert_eq!(message.trim().lines().count(), 1, "one line: {message}");

    // Bytes of the body changed and the CRC made valid again, as a hostile file would
    // be: drawn, or refused with one line and exit 2; never a panic or an abort.
    let body = &good[checkpoint::HEADER_LEN..];
    let mut invalid = 0;
    for position in (0..body.len()).step_by(body.len() / 30 + 1) {
        for byte in [0x00, 0xff] {
            let mut changed = body.to_vec();
            changed[position] = byte;
            std::fs::write(&file, checkpoint::frame(&changed)).expect("write");
            let output = value_map(&out);
            let message = stderr(&output);
            match output.status.code() {
                Some(0) => {}
                Some(2) => {
                    assert_eq!(message.trim().lines().count(), 1, "{position}: {message}");
                    invalid += usize::from(message.contains("holds an invalid learner"));
                }
                _ => panic!("byte {position} = {byte:#x}: {}: {message}", output.status),
            }
        }
    }
    assert!(invalid > 0, "no changed body reached the learner's checks");
}
