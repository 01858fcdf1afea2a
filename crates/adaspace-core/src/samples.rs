//! Sample files for `adaspace adapt`: CSV, one point per line, comma-separated, no
//! header. Parsing is strict: a malformed line, a wrong number of columns or a
//! non-finite value is an error naming the line.

/// Why a sample file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplesError {
    #[error("line {line}: expected {dims} comma-separated values, got {got}")]
    Columns { line: usize, dims: usize, got: usize },
    #[error("line {line}, column {column}: {text:?} is not a number")]
    NotANumber { line: usize, column: usize, text: String },
    #[error("line {line}, column {column}: {value} is not finite")]
    NotFinite { line: usize, column: usize, value: f64 },
    #[error("the file holds no samples")]
    Empty,
}

/// Parses `text` into packed rows of `dims` values. Blank lines are skipped.
pub fn parse_csv(text: &str, dims: usize) -> Result<Vec<f64>, SamplesError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let raw = raw.trim();
        if raw.is_empty() {
            continue;
        }
        let mut got = 0;
        for (c, field) in raw.split(',').enumerate() {
            got += 1;
            if got > dims {
                continue;
            }
            let field = field.trim();
            let value: f64 = field.parse().map_err(|_| SamplesError::NotANumber {
                line,
                column: c + 1,
                text: field.to_owned(),
            })?;
            if !value.is_finite() {
                return Err(SamplesError::NotFinite { line, column: c + 1, value });
            }
            out.push(value);
        }
        if got != dims {
            return Err(SamplesError::Columns { line, dims, got });
        }
    }
    if out.is_empty() {
        return Err(SamplesError::Empty);
    }
    Ok(out)
}

/// Writes packed rows as CSV, shortest round-trip formatting.
pub fn to_csv(rows: &[f64], dims: usize) -> String {
    let mut s = String::with_capacity(rows.len() * 12);
    for row in rows.chunks_exact(dims) {
        for (j, v) in row.iter().enumerate() {
            if j > 0 {
                s.push(',');
            }
            s.push_str(&v.to_string());
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_rows_and_names_bad_lines() {
        assert_eq!(parse_csv("0.1,0.2\n\n0.3, 0.4\n", 2).unwrap(), vec![0.1, 0.2, 0.3, 0.4]);
        assert_eq!(
            parse_csv("0.1,0.2\n0.3\n", 2),
            Err(SamplesError::Columns { line: 2, dims: 2, got: 1 })
        );
        assert_eq!(
            parse_csv("0.1,0.2,0.3\n", 2),
            Err(SamplesError::Columns { line: 1, dims: 2, got: 3 })
        );
        assert!(matches!(
            parse_csv("0.1,x\n", 2),
            Err(SamplesError::NotANumber { line: 1, column: 2, .. })
        ));
        assert!(matches!(
            parse_csv("0.5\nNaN\n", 1),
            Err(SamplesError::NotFinite { line: 2, column: 1, .. })
        ));
        assert_eq!(parse_csv("\n", 1), Err(SamplesError::Empty));
    }

    #[test]
    fn csv_round_trips() {
        let rows = vec![0.1, 0.25, 1.0 / 3.0, 0.0];
        assert_eq!(parse_csv(&to_csv(&rows, 2), 2).unwrap(), rows);
    }
}
