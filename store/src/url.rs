//! `s3://BUCKET/PREFIX` addresses.

use std::fmt;

use crate::StoreError;

/// Longest prefix accepted (S3 keys are at most 1024 bytes; the rest is
/// left for a take's own keys).
pub const MAX_PREFIX_BYTES: usize = 512;

/// A bucket and a key prefix (no leading or trailing `/`; empty for the
/// bucket's root).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct S3Url {
    pub bucket: String,
    pub prefix: String,
}

impl S3Url {
    /// Parses `s3://BUCKET[/PREFIX]`. The bucket follows S3's naming rules
    /// (3 to 63 of `[a-z0-9.-]`, starting and ending with a letter or
    /// digit, no `..`); the prefix is `/`-separated names, none empty, `.`
    /// or `..`, without control characters. A trailing `/` is dropped.
    pub fn parse(text: &str) -> Result<Self, StoreError> {
        let bad = |message: String| StoreError::BadUrl {
            url: text.chars().take(MAX_PREFIX_BYTES + 80).collect(),
            message,
        };
        let rest = text
            .strip_prefix("s3://")
            .ok_or_else(|| bad("expected s3://BUCKET/PREFIX".into()))?;
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        check_bucket(bucket).map_err(|m| bad(format!("bucket {bucket:?}: {m}")))?;
        let prefix = prefix.strip_suffix('/').unwrap_or(prefix);
        if prefix.len() > MAX_PREFIX_BYTES {
            return Err(bad(format!(
                "prefix: {} bytes, at most {MAX_PREFIX_BYTES}",
                prefix.len()
            )));
        }
        if !prefix.is_empty() {
            for name in prefix.split('/') {
                if name.is_empty() || name == "." || name == ".." {
                    return Err(bad(format!(
                        "prefix: {name:?} is not a name (empty, `.` and `..` are refused)"
                    )));
                }
                if name.chars().any(|c| c.is_control() || c == '\\') {
                    return Err(bad(format!(
                        "prefix: {name:?} holds a control character or `\\`"
                    )));
                }
            }
        }
        Ok(Self {
            bucket: bucket.to_owned(),
            prefix: prefix.to_owned(),
        })
    }

    /// The address of `name` under this prefix (a take's, for a take id).
    pub fn join(&self, name: &str) -> Self {
        Self {
            bucket: self.bucket.clone(),
            prefix: join_key(&self.prefix, name),
        }
    }

    /// The full key of `rel` under the prefix.
    pub fn key(&self, rel: &str) -> String {
        join_key(&self.prefix, rel)
    }

    /// The last name of the prefix (a take's id, for a take's address).
    pub fn last_name(&self) -> Option<&str> {
        self.prefix.rsplit('/').next().filter(|n| !n.is_empty())
    }
}

pub(crate) fn join_key(prefix: &str, rel: &str) -> String {
    if prefix.is_empty() {
        rel.to_owned()
    } else if rel.is_empty() {
        prefix.to_owned()
    } else {
        format!("{prefix}/{rel}")
    }
}

impl fmt::Display for S3Url {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.prefix.is_empty() {
            write!(f, "s3://{}", self.bucket)
        } else {
            write!(f, "s3://{}/{}", self.bucket, self.prefix)
        }
    }
}

fn check_bucket(bucket: &str) -> Result<(), String> {
    if bucket.is_empty() {
        return Err("the bucket is empty".into());
    }
    if !(3..=63).contains(&bucket.len()) {
        return Err(format!("{} characters, 3 to 63 are allowed", bucket.len()));
    }
    if !bucket
        .bytes()
        .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || matches!(b, b'.' | b'-'))
    {
        return Err("only lowercase letters, digits, `.` and `-` are allowed".into());
    }
    let alnum = |b: u8| b.is_ascii_lowercase() || b.is_ascii_digit();
    if !(alnum(bucket.as_bytes()[0]) && alnum(bucket.as_bytes()[bucket.len() - 1])) {
        return Err("must start and end with a letter or digit".into());
    }
    if bucket.contains("..") {
        return Err("`..` is not allowed".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_into_bucket_and_prefix() {
        for (text, bucket, prefix) in [
            ("s3://takes", "takes", ""),
            ("s3://takes/", "takes", ""),
            ("s3://my-bucket.1/a/b", "my-bucket.1", "a/b"),
            ("s3://abc/a/b/", "abc", "a/b"),
        ] {
            let url = S3Url::parse(text).unwrap();
            assert_eq!((url.bucket.as_str(), url.prefix.as_str()), (bucket, prefix));
        }
        let url = S3Url::parse("s3://abc/takes").unwrap().join("t1");
        assert_eq!(url.to_string(), "s3://abc/takes/t1");
        assert_eq!(url.key("cameras/0.raw"), "takes/t1/cameras/0.raw");
        assert_eq!(url.last_name(), Some("t1"));
        assert_eq!(S3Url::parse("s3://abc").unwrap().key("x"), "x");
    }

    #[test]
    fn bad_addresses_are_refused_naming_what_is_wrong() {
        for (text, says) in [
            ("http://abc/x", "expected s3://"),
            ("s3://", "the bucket is empty"),
            ("s3:///x", "the bucket is empty"),
            ("s3://ab", "3 to 63"),
            ("s3://Abc", "lowercase"),
            ("s3://a_b", "lowercase"),
            ("s3://-ab", "start and end"),
            ("s3://a..b", "`..`"),
            ("s3://abc/a//b", "not a name"),
            ("s3://abc/a/../b", "not a name"),
            ("s3://abc/a\nb", "control"),
        ] {
            let err = S3Url::parse(text).unwrap_err().to_string();
            assert!(err.contains(says), "{text}: {err} lacks {says}");
        }
        let long = format!("s3://abc/{}", "a".repeat(MAX_PREFIX_BYTES + 1));
        assert!(
            S3Url::parse(&long)
                .unwrap_err()
                .to_string()
                .contains("at most 512")
        );
    }
}
