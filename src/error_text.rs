//! One line for an error and its causes, for logs and the command line.
//!
//! Errors here keep their cause as a typed [`std::error::Error::source`]; many also name it in
//! their own message, so that `to_string()` alone says what happened. Printing the chain link
//! by link would then say the cause twice: [`chain`] leaves out a cause whose text the line
//! already holds.

use std::error::Error;

/// `error: cause: cause of the cause`, each cause once.
pub fn chain(error: &(dyn Error + 'static)) -> String {
    let mut line = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !text.is_empty() && !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        cause = c.source();
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        /// Names its cause in its message, as most errors of the crate do.
        #[error("out.mcap: cannot create: {source}")]
        Embeds {
            #[source]
            source: std::io::Error,
        },
        /// Leaves its cause to the chain.
        #[error("source.replay.path = x.mcap: cannot be opened")]
        Chains {
            #[source]
            source: std::io::Error,
        },
    }

    fn not_found() -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")
    }

    #[test]
    fn a_cause_is_printed_once_whether_or_not_the_message_names_it() {
        let e = Outer::Embeds {
            source: not_found(),
        };
        assert_eq!(chain(&e), "out.mcap: cannot create: no such file");
        let e = Outer::Chains {
            source: not_found(),
        };
        assert_eq!(
            chain(&e),
            "source.replay.path = x.mcap: cannot be opened: no such file"
        );
    }
}
