//! `scarad-packaging OUT_DIR`: the man pages and shell completions of scarad, scaractl and
//! vcan-sim, generated from their clap definitions, for the Debian package (`scripts/package`).
//! It writes `OUT_DIR/man/NAME.1` (and `NAME-SUBCOMMAND.1` for each subcommand),
//! `OUT_DIR/bash/NAME`, `OUT_DIR/zsh/_NAME` and `OUT_DIR/fish/NAME.fish`, the names the
//! package installs them under.

use anyhow::{bail, Context};
use clap::CommandFactory;
use clap_complete::Shell;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

/// The command lines the package ships.
fn commands() -> [clap::Command; 3] {
    [scarad::cli::Cli::command(), scarad::ctl_cli::Cli::command(), vcan_sim::cli::Cli::command()]
}

const SHELLS: [Shell; 3] = [Shell::Bash, Shell::Zsh, Shell::Fish];

/// Where a shell's completion of `name` goes under OUT_DIR: in a directory named after the
/// shell, under the file name the shell looks for.
fn completion_file(shell: Shell, name: &str) -> PathBuf {
    let file = match shell {
        Shell::Zsh => format!("_{name}"),
        Shell::Fish => format!("{name}.fish"),
        _ => name.to_string(),
    };
    Path::new(&shell.to_string()).join(file)
}

/// Writes the pages of `command` and of its subcommands into `dir`. Unlike
/// clap_mangen::generate_to, every page names the package and its version as its source
/// (subcommands have no version of their own).
fn write_man_pages(command: clap::Command, dir: &Path) -> std::io::Result<()> {
    for sub in command.get_subcommands().filter(|s| !s.is_hide_set()) {
        write_man_pages(sub.clone(), dir)?;
    }
    let source = concat!("scarad ", env!("CARGO_PKG_VERSION"));
    clap_mangen::Man::new(command).source(source).generate_to(dir).map(drop)
}

/// Writes everything into `out`, after removing what an earlier run left in its
/// subdirectories (a page of a removed subcommand must not reach the package). Returns the
/// number of man pages and of completion files.
fn write_all(out: &Path) -> anyhow::Result<(usize, usize)> {
    let man = out.join("man");
    let dirs = std::iter::once(man.clone()).chain(SHELLS.map(|shell| out.join(shell.to_string())));
    for dir in dirs {
        if dir.exists() {
            fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
        }
        fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut completions = 0;
    for mut command in commands() {
        // Built first, as clap_mangen::generate_to does, so that the subcommands' pages are
        // named scaractl-jog.1 (not jog.1); without its `help` subcommand, which has no page.
        let mut root = command.clone().disable_help_subcommand(true);
        root.build();
        write_man_pages(root, &man).with_context(|| format!("writing man pages into {}", man.display()))?;
        let name = command.get_name().to_string();
        for shell in SHELLS {
            let path = out.join(completion_file(shell, &name));
            let mut file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            clap_complete::generate(shell, &mut command, &name, &mut file);
            completions += 1;
        }
    }
    let pages = fs::read_dir(&man).with_context(|| format!("reading {}", man.display()))?.count();
    Ok((pages, completions))
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args_os().skip(1);
    let (Some(out), None) = (args.next(), args.next()) else {
        bail!("usage: scarad-packaging OUT_DIR (writes man/, bash/, zsh/ and fish/ into OUT_DIR)");
    };
    let out = PathBuf::from(out);
    let (pages, completions) = write_all(&out)?;
    println!("scarad-packaging: wrote {pages} man pages and {completions} shell completions into {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_lines_are_consistent() {
        for command in commands() {
            command.debug_assert();
        }
    }

    /// NAME.1 for a command, NAME-SUB.1 and NAME-SUB-SUBSUB.1 for its subcommands.
    fn page_names(prefix: &str, command: &clap::Command, names: &mut Vec<String>) {
        let name = format!("{prefix}{}", command.get_name());
        for sub in command.get_subcommands() {
            page_names(&format!("{name}-"), sub, names);
        }
        names.push(format!("{name}.1"));
    }

    #[test]
    fn writes_a_page_per_command_and_subcommand_and_replaces_stale_files() {
        let out = tempfile::tempdir().unwrap();
        let stale = out.path().join("man/scaractl-removed.1");
        fs::create_dir_all(stale.parent().unwrap()).unwrap();
        fs::write(&stale, "").unwrap();
        let (pages, completions) = write_all(out.path()).unwrap();

        let mut expected = Vec::new();
        for command in commands() {
            page_names("", &command, &mut expected);
        }
        expected.sort();
        let mut written: Vec<String> = fs::read_dir(out.path().join("man"))
            .unwrap()
            .map(|entry| entry.unwrap().file_name().into_string().unwrap())
            .collect();
        written.sort();
        assert_eq!(written, expected);
        assert_eq!(pages, expected.len());
        assert!(expected.contains(&"scaractl-record-start.1".to_string()), "{expected:?}");
        for page in &written {
            let text = fs::read_to_string(out.path().join("man").join(page)).unwrap();
            let title = format!(".TH {} 1 ", page.trim_end_matches(".1"));
            assert!(text.contains(&title), "{page}: no `{title}` line");
        }

        assert_eq!(completions, 9);
        for name in ["scarad", "scaractl", "vcan-sim"] {
            for file in [format!("bash/{name}"), format!("zsh/_{name}"), format!("fish/{name}.fish")] {
                let text = fs::read_to_string(out.path().join(&file)).unwrap();
                assert!(text.contains(name), "{file} does not complete {name}");
            }
        }
    }
}
