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

/// Parses `text` into packed rows of `dims` values. Blank lines are skipped; fields may
/// carry surrounding whitespace; lines may end in `\r\n`.
pub fn parse_csv(text: &str, dims: usize) -> Result<Vec<f64>, SamplesError> {
    // One pass over the bytes, each field cut where its delimiter is found: a sample
    // file is mostly digits, and splitting lines and then fields with the generic str
    // patterns cost as much as parsing the numbers.
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len() / 8);
    let mut line = 0;
    let mut pos = 0;
    while pos < bytes.len() {
        line += 1;
        let mut got = 0;
        let mut field_start = pos;
        let row_start = out.len();
        loop {
            let b = bytes.get(pos).copied().unwrap_or(b'\n');
            if b != b',' && b != b'\n' {
                pos += 1;
                continue;
            }
            let mut field = &text[field_start..pos];
            if b == b'\n' {
                field = field.strip_suffix('\r').unwrap_or(field);
            }
            field_start = pos + 1;
            pos += 1;
            if b == b'\n' && got == 0 && field.trim().is_empty() {
                break; // a blank line
            }
            got += 1;
            if got <= dims {
                out.push(parse_field(field, line, got)?);
            }
            if b == b'\n' {
                if got != dims {
                    return Err(SamplesError::Columns { line, dims, got });
                }
                break;
            }
        }
        debug_assert!(out.len() == row_start || out.len() == row_start + dims);
    }
    if out.is_empty() {
        return Err(SamplesError::Empty);
    }
    Ok(out)
}

#[inline]
fn parse_field(field: &str, line: usize, column: usize) -> Result<f64, SamplesError> {
    // The common field has no surrounding space; trim (Unicode) only otherwise.
    let b = field.as_bytes();
    let plain = matches!((b.first(), b.last()), (Some(x), Some(y))
        if x.is_ascii_graphic() && y.is_ascii_graphic());
    let field = if plain { field } else { field.trim() };
    let value: f64 = field.parse().map_err(|_| SamplesError::NotANumber {
        line,
        column,
        text: field.to_owned(),
    })?;
    if !value.is_finite() {
        return Err(SamplesError::NotFinite { line, column, value });
    }
    Ok(value)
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
        assert_eq!(
            parse_csv("0.5\r\n\r\n 0.25 \r\n\u{a0}0.75\n", 1).unwrap(),
            vec![0.5, 0.25, 0.75]
        );
        assert_eq!(parse_csv("1,2", 2).unwrap(), vec![1.0, 2.0]);
        assert!(matches!(
            parse_csv("1,\n", 2),
            Err(SamplesError::NotANumber { line: 1, column: 2, .. })
        ));
    }

    #[test]
    fn csv_round_trips() {
        let rows = vec![0.1, 0.25, 1.0 / 3.0, 0.0];
        assert_eq!(parse_csv(&to_csv(&rows, 2), 2).unwrap(), rows);
    }
}
