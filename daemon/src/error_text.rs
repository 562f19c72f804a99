//! An error with its causes, as one line that says each of them once: many errors of the
//! workspace put their cause into their own message already (a file's error quotes the TOML
//! parser's), and printing the chain would say it twice.

/// `error` and each cause not already said, joined by ": ".
pub fn one_line(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_already_in_the_message_is_said_once_and_the_others_in_order() {
        let file = std::path::Path::new("/nonexistent/path.toml");
        let e = anyhow::Error::from(scarad_config::Scenario::load(file).unwrap_err()).context("scaractl path");
        let text = one_line(&e);
        assert_eq!(text.matches("No such file or directory").count(), 1, "{text}");
        assert!(text.starts_with("scaractl path: /nonexistent/path.toml: No such file"), "{text}");
        let e = anyhow::anyhow!("the drive said no").context("node 2").context("bringing up the drives");
        assert_eq!(one_line(&e), "bringing up the drives: node 2: the drive said no");
    }
}
