//! Slurm: `prepare.sbatch`, `chunks.sbatch` (a job array, one task per chunk, the task id
//! picking the frame range) and `merge.sbatch`, chained with `sbatch --dependency=afterok`.
//! The merge is submitted with `--kill-on-invalid-dep=yes`: when a chunk fails or is cancelled
//! Slurm drops it instead of leaving it pending forever, and `farm resubmit` submits a new one.

use std::path::Path;

use super::{Engine, FarmError, FarmJob, Submission, file_error, shell_line, shell_quote};
use crate::pipeline::run::write_atomic;

pub struct Slurm {
    /// Extra `#SBATCH` lines for every script (`--partition=cpu`, `--time=1:00:00`, ...).
    pub options: Vec<String>,
}

impl Slurm {
    fn header(&self, name: &str, extra: &[String]) -> String {
        let mut s = format!("#!/bin/sh\n#SBATCH --job-name={}\n", sbatch_word(name));
        for o in extra.iter().chain(&self.options) {
            s.push_str(&format!("#SBATCH {o}\n"));
        }
        s
    }
}

/// Slurm splits `#SBATCH` lines on white space: keep job names to one word.
fn sbatch_word(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

impl Engine for Slurm {
    fn name(&self) -> &'static str {
        "slurm"
    }

    fn write(&self, job: &FarmJob, dir: &Path) -> Result<Submission, FarmError> {
        for o in &self.options {
            if !o.starts_with('-') || o.contains('\n') {
                return Err(FarmError::Invalid(format!(
                    "--slurm-option '{o}' is not an sbatch option (like --partition=cpu)"
                )));
            }
        }
        let logs = dir.join("logs");
        std::fs::create_dir_all(&logs).map_err(|e| file_error(&logs, e))?;
        let mut files = Vec::new();
        let mut write = |name: &str, text: String| -> Result<String, FarmError> {
            let path = dir.join(name);
            write_atomic(&path, text.as_bytes())?;
            files.push(path.clone());
            Ok(shell_quote(&path.display().to_string()))
        };
        let log = |pattern: &str| {
            format!(
                "--output={}",
                shell_quote(&logs.join(pattern).display().to_string())
            )
        };
        let mut commands = Vec::new();
        let mut after: Option<&str> = None;
        let dependency = |after: Option<&str>| match after {
            Some(v) => format!(" --dependency=afterok:\"${{{v}%%;*}}\""),
            None => String::new(),
        };
        let mut ids = Vec::new();
        if let Some(p) = &job.prepare {
            let script = write(
                "prepare.sbatch",
                format!(
                    "{}exec {}\n",
                    self.header(&format!("{}-prepare", job.name), &[]),
                    shell_line(&p.argv)
                ),
            )?;
            commands.push(format!(
                "prepare=$(sbatch --parsable {} {script})",
                log("prepare-%j.out")
            ));
            after = Some("prepare");
            ids.push("prepare=$prepare");
        }
        if !job.chunks.is_empty() {
            let mut cases = String::new();
            for (i, c) in job.chunks.iter().enumerate() {
                let expected: Vec<String> = job
                    .solve_argv
                    .iter()
                    .cloned()
                    .chain(["--frames".into(), format!("{}-{}", c.frames.0, c.frames.1)])
                    .collect();
                if c.argv != expected {
                    return Err(FarmError::Invalid(format!(
                        "chunk {}-{}'s command is not the job's solve with --frames",
                        c.frames.0, c.frames.1
                    )));
                }
                cases.push_str(&format!("  {i}) frames={}-{} ;;\n", c.frames.0, c.frames.1));
            }
            let text = format!(
                "{}# Array task i solves chunk i.\ncase \"${{SLURM_ARRAY_TASK_ID:?not run as a \
                 Slurm array task}}\" in\n{cases}  *) echo \"facesolve farm: this job has no \
                 chunk $SLURM_ARRAY_TASK_ID\" >&2; exit 2 ;;\nesac\nexec {} --frames \"$frames\"\n",
                self.header(
                    &format!("{}-solve", job.name),
                    &[format!("--array=0-{}", job.chunks.len() - 1)]
                ),
                shell_line(&job.solve_argv)
            );
            let script = write("chunks.sbatch", text)?;
            commands.push(format!(
                "chunks=$(sbatch --parsable {}{} {script})",
                log("solve-%A_%a.out"),
                dependency(after)
            ));
            after = Some("chunks");
            ids.push("chunks=$chunks");
        }
        let script = write(
            "merge.sbatch",
            format!(
                "{}exec {}\n",
                self.header(
                    &format!("{}-merge", job.name),
                    &["--kill-on-invalid-dep=yes".into()]
                ),
                shell_line(&job.merge.argv)
            ),
        )?;
        commands.push(format!(
            "merge=$(sbatch --parsable {}{} {script})",
            log("merge-%j.out"),
            dependency(after)
        ));
        ids.push("merge=$merge");
        commands.push(format!("echo \"slurm {}\"", ids.join(" ")));
        Ok(Submission { files, commands })
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::spec;
    use super::super::{EngineKind, split};

    #[test]
    fn an_array_of_chunks_between_prepare_and_merge() {
        let s = spec(EngineKind::Slurm);
        let job = s.job(&split(1001, 1012, 5), true);
        let dir = tempfile::tempdir().unwrap();
        let sub = s.engine.writer(&s).write(&job, dir.path()).unwrap();
        let read = |n: &str| std::fs::read_to_string(dir.path().join(n)).unwrap();
        let chunks = read("chunks.sbatch");
        assert!(chunks.contains("#SBATCH --array=0-2\n"), "{chunks}");
        assert!(chunks.contains("#SBATCH --partition=cpu\n"), "{chunks}");
        assert!(chunks.contains(
            "  0) frames=1001-1005 ;;\n  1) frames=1006-1010 ;;\n  2) frames=1011-1012 ;;"
        ));
        assert!(chunks.contains(
            "exec /opt/facesolve/bin/facesolve solve '/shows/a b/shoot.toml' --out '/shows/a b/run' \
             --cameras cam0,cam1 --frames \"$frames\"\n"
        ), "{chunks}");
        assert!(read("prepare.sbatch").ends_with("--cameras cam0,cam1 --prepare\n"));
        let merge = read("merge.sbatch");
        assert!(
            merge.contains("#SBATCH --kill-on-invalid-dep=yes"),
            "{merge}"
        );
        assert!(merge.ends_with("--cameras cam0,cam1 --merge\n"), "{merge}");
        assert_eq!(sub.commands.len(), 4);
        assert!(
            sub.commands[1].contains("--dependency=afterok:\"${prepare%%;*}\""),
            "{:?}",
            sub.commands
        );
        assert!(
            sub.commands[2].contains("--dependency=afterok:\"${chunks%%;*}\""),
            "{:?}",
            sub.commands
        );
        assert!(dir.path().join("logs").is_dir());
    }

    #[test]
    fn the_array_script_gives_each_task_its_chunk() {
        let s = spec(EngineKind::Slurm);
        let job = s.job(&[(3, 4), (9, 12)], true);
        let dir = tempfile::tempdir().unwrap();
        s.engine.writer(&s).write(&job, dir.path()).unwrap();
        // Run the array script with `exec` replaced by echo: what would each task run?
        let text = std::fs::read_to_string(dir.path().join("chunks.sbatch")).unwrap();
        let text = text.replace("exec ", "echo ");
        for (task, frames) in [("0", "3-4"), ("1", "9-12")] {
            let out = std::process::Command::new("sh")
                .arg("-c")
                .arg(&text)
                .env("SLURM_ARRAY_TASK_ID", task)
                .output()
                .unwrap();
            let line = String::from_utf8_lossy(&out.stdout);
            assert!(
                line.trim_end().ends_with(&format!("--frames {frames}")),
                "{line}"
            );
        }
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(&text)
            .env("SLURM_ARRAY_TASK_ID", "2")
            .output()
            .unwrap();
        assert!(!out.status.success());
    }

    #[test]
    fn merge_only_and_bad_options() {
        let mut s = spec(EngineKind::Slurm);
        let job = s.job(&[], true);
        let dir = tempfile::tempdir().unwrap();
        let sub = s.engine.writer(&s).write(&job, dir.path()).unwrap();
        assert_eq!(sub.commands.len(), 2);
        assert!(
            !sub.commands[0].contains("--dependency"),
            "{:?}",
            sub.commands
        );
        assert!(!dir.path().join("chunks.sbatch").exists());
        s.slurm_options = vec!["partition cpu".into()];
        let e = s
            .engine
            .writer(&s)
            .write(&job, dir.path())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("partition cpu"), "{e}");
    }
}
