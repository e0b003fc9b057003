//! The README's commands, run as written.
//!
//! - The two set-up commands: the README shows exactly `cargo run --release -- run` and the test
//!   command `.ci/run` runs, and the main job (`rootvio run`, no argument) succeeds with the
//!   figures it promises.
//! - Every `rootvio run` line of the "Real datasets" block runs on a rendered stand-in for the
//!   dataset it names, made by `rootvio simulate` with the same calibration file, so a shipped
//!   calibration or setting that stops loading, or a README line that stops parsing, fails here.
//!   Every calibration and setting under `datasets/` must appear in one of those lines.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `rootvio ARGS` from the repository root, where the README's relative paths hold.
fn rootvio(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rootvio"))
        .args(args)
        .current_dir(repo())
        .output()
        .expect("spawn rootvio")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn readme() -> String {
    std::fs::read_to_string(repo().join("README.md")).expect("README.md")
}

/// The lines of the first ```sh block after the line containing `marker`, with their
/// README line numbers.
fn block_after(readme: &str, marker: &str) -> Vec<(usize, String)> {
    let mut lines = readme.lines().enumerate().map(|(i, l)| (i + 1, l));
    lines
        .by_ref()
        .find(|(_, l)| l.contains(marker))
        .unwrap_or_else(|| panic!("README has no line containing {marker:?}"));
    lines
        .by_ref()
        .find(|(_, l)| l.trim() == "```sh")
        .expect("a ```sh block after the marker");
    lines
        .take_while(|(_, l)| l.trim() != "```")
        .map(|(n, l)| (n, l.to_string()))
        .collect()
}

/// The commands of a block: comment lines and trailing `# …` comments dropped.
fn commands(block: &[(usize, String)]) -> Vec<(usize, String)> {
    block
        .iter()
        .filter_map(|(n, l)| {
            let cmd = l.split(" #").next().unwrap_or("").trim();
            (!cmd.is_empty() && !cmd.starts_with('#')).then(|| (*n, cmd.to_string()))
        })
        .collect()
}

#[test]
fn the_two_setup_commands_are_the_readmes_and_ci_runs_the_test_command() {
    let r = readme();
    let cmds = commands(&block_after(&r, "## Set up on a fresh machine"));
    let cmds: Vec<&str> = cmds.iter().map(|(_, c)| c.as_str()).collect();
    assert_eq!(
        cmds,
        [
            "cargo run --release -- run",
            "cargo test --workspace --release"
        ],
        "the README's set-up block must hold exactly the two commands"
    );
    let ci = std::fs::read_to_string(repo().join(".ci/run")).expect(".ci/run");
    assert!(
        ci.lines().any(|l| l.trim() == cmds[1]),
        ".ci/run does not run the README's test command {:?}",
        cmds[1]
    );
}

/// The main job: what `cargo run --release -- run` runs (the binary with no argument).
#[test]
fn the_main_command_renders_runs_and_prints_its_figures() {
    let o = rootvio(&["run".to_string()]);
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "stdout:\n{out}\nstderr:\n{err}");
    let all = format!("{out}{err}");
    for needle in [
        "rendered ",
        "ATE (align se3",
        "frames/s",
        "real-time factor",
    ] {
        assert!(all.contains(needle), "{needle:?} missing in:\n{all}");
    }
    let ate: f64 = all
        .lines()
        .find_map(|l| l.strip_prefix("ATE (align se3, "))
        .and_then(|l| l.split("): ").nth(1))
        .and_then(|l| l.split(" m").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no ATE figure in:\n{all}"));
    assert!(
        ate < 0.02,
        "main command ATE {ate} m (README promises mm level)"
    );
}

/// What a README dataset placeholder stands for.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
enum Kind {
    Euroc,
    Tumvi,
    Kitti,
    Mcap,
}

fn kind(dataset: &str) -> Kind {
    if dataset.ends_with(".mcap") {
        Kind::Mcap
    } else if dataset.starts_with("EUROC/") {
        Kind::Euroc
    } else if dataset.starts_with("TUMVI/") {
        Kind::Tumvi
    } else if dataset.starts_with("KITTI/") {
        Kind::Kitti
    } else {
        panic!("README dataset placeholder {dataset:?} is not EUROC/…, TUMVI/…, KITTI/… or *.mcap")
    }
}

fn flag<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .map(|i| args.get(i + 1).expect("flag value").as_str())
}

/// Renders the stand-in for `kind` with calibration `calib` (None: the simulator's EuRoC rig)
/// and returns the path to pass as `--dataset`.
fn render(dir: &Path, kind: Kind, calib: Option<&str>) -> PathBuf {
    let mut a: Vec<String> = [
        "simulate",
        "--quiet",
        "--duration",
        "5",
        "--seed",
        "2",
        "--out",
    ]
    .map(String::from)
    .into();
    a.push(dir.display().to_string());
    match kind {
        Kind::Kitti => a.extend(["--format", "kitti"].map(String::from)),
        Kind::Mcap => a.extend(["--format", "mcap"].map(String::from)),
        Kind::Euroc | Kind::Tumvi => {}
    }
    if let Some(c) = calib {
        a.extend(["--calib".to_string(), c.to_string()]);
        let imu = repo().join(c).with_file_name("kalibr_imu_chain.yaml");
        if !c.ends_with(".json") && imu.is_file() {
            a.extend(["--calib-imu".to_string(), imu.display().to_string()]);
        }
    }
    let o = rootvio(&a);
    assert!(
        o.status.success(),
        "rootvio {}:\n{}",
        a.join(" "),
        text(&o.stderr)
    );
    if kind == Kind::Mcap {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|e| e == "mcap"))
            .expect("simulate --format mcap writes a .mcap")
    } else {
        dir.to_path_buf()
    }
}

#[test]
fn every_real_dataset_command_runs_on_a_rendered_stand_in() {
    let r = readme();
    let cmds = commands(&block_after(&r, "<!-- readme-test: datasets"));
    assert!(cmds.len() >= 8, "the datasets block lost its commands");
    let tmp = tempfile::tempdir().unwrap();
    let mut rendered: HashMap<(Kind, Option<String>), PathBuf> = HashMap::new();
    let mut used: Vec<String> = Vec::new();
    for (line, cmd) in &cmds {
        let words: Vec<String> = cmd.split_whitespace().map(String::from).collect();
        assert_eq!(
            words[..2],
            ["rootvio", "run"],
            "README.md:{line}: not a `rootvio run` command"
        );
        let mut args = words[1..].to_vec();
        for f in ["--calib", "--config"] {
            if let Some(p) = flag(&args, f) {
                assert!(
                    repo().join(p).is_file(),
                    "README.md:{line}: {f} {p} does not exist"
                );
                used.push(p.to_string());
            }
        }
        let dataset = flag(&args, "--dataset")
            .unwrap_or_else(|| panic!("README.md:{line}: no --dataset"))
            .to_string();
        let k = kind(&dataset);
        let calib = flag(&args, "--calib").map(String::from);
        let key = (k, calib.clone());
        let n = rendered.len();
        let data = rendered
            .entry(key)
            .or_insert_with(|| render(&tmp.path().join(format!("d{n}")), k, calib.as_deref()))
            .clone();
        let i = args.iter().position(|a| *a == dataset).unwrap();
        args[i] = data.display().to_string();
        let report = tmp.path().join(format!("report{line}.json"));
        args.extend(["--quiet".to_string(), "--report".to_string()]);
        args.push(report.display().to_string());
        let o = rootvio(&args);
        assert!(
            o.status.success(),
            "README.md:{line}: `{cmd}` failed on the rendered stand-in:\n{}",
            text(&o.stderr)
        );
        let rep: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        let ate = rep["ate"]["rmse_m"].as_f64().expect("ATE in the report");
        // 5 s: a 50 m drive for KITTI (VO, ≤ 1 % of the distance), a room flight otherwise
        let bound = if k == Kind::Kitti { 0.5 } else { 0.03 };
        assert!(
            ate < bound,
            "README.md:{line}: `{cmd}`: ATE {ate} m on the rendered stand-in (bound {bound} m)"
        );
        if k == Kind::Kitti {
            assert_eq!(rep["vo"], true, "README.md:{line}: KITTI must run as VO");
        }
    }
    // every shipped calibration and setting is used by a tested line
    for sub in ["euroc", "tumvi", "kitti"] {
        for e in std::fs::read_dir(repo().join("datasets").join(sub)).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            let shipped = name.ends_with(".json")
                || name.ends_with(".toml")
                || name == "kalibr_imucam_chain.yaml";
            let rel = format!("datasets/{sub}/{name}");
            assert!(
                !shipped || used.contains(&rel),
                "{rel} is shipped but no command of the README's datasets block uses it"
            );
        }
    }
}
