//! Addresses, masking and messages of the store.

use super::*;

#[test]
fn addresses_parse() {
    assert_eq!(parse_address("runs/store").unwrap(), Location::Local(PathBuf::from("runs/store")));
    assert_eq!(parse_address("file:///tmp/s").unwrap(), Location::Local(PathBuf::from("/tmp/s")));
    assert_eq!(parse_address("file://localhost/tmp/s").unwrap(), Location::Local(PathBuf::from("/tmp/s")));
    assert_eq!(parse_address("memory://").unwrap(), Location::Memory);
    assert_eq!(
        parse_address("s3://fleet/lab/a/").unwrap(),
        Location::S3 { bucket: "fleet".into(), prefix: "lab/a".into() }
    );
    assert_eq!(parse_address("s3://fleet").unwrap(), Location::S3 { bucket: "fleet".into(), prefix: String::new() });
}

#[test]
fn bad_addresses_are_refused_without_their_credentials() {
    for (url, needle) in [
        ("", "empty"),
        ("http://host/x", "use a folder, file://, s3:// or memory://"),
        ("gs://bucket/x", "use a folder"),
        ("file://relative/x", "absolute path"),
        ("memory://x", "memory://"),
        ("s3://", "invalid bucket name"),
        ("s3://Bad_Bucket/x", "invalid bucket name"),
        ("s3://b/x", "invalid bucket name"),
        ("s3://fleet/a//b", "segment \"\""),
        ("s3://fleet/a/../b", "segment \"..\""),
        ("s3://fleet/a?x=1", "no query"),
        ("s3://host:9000/fleet", "AWS_ENDPOINT_URL"),
    ] {
        let error = parse_address(url).unwrap_err().to_string();
        assert!(error.contains(needle), "{url}: {error}");
    }
    let error = parse_address("s3://AKIDSECRET:hunter2@fleet/lab").unwrap_err().to_string();
    assert!(error.contains("AWS_ACCESS_KEY_ID"), "{error}");
    assert!(!error.contains("hunter2") && !error.contains("AKIDSECRET"), "{error}");
    assert!(error.contains("s3://***@fleet/lab"), "{error}");
}

#[test]
fn a_nested_error_names_its_kind_once() {
    #[derive(Debug)]
    struct Nested(&'static str, Option<Box<Nested>>);
    impl fmt::Display for Nested {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str(self.0)
        }
    }
    impl std::error::Error for Nested {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|e| e as &(dyn std::error::Error + 'static))
        }
    }
    let error = Nested(
        "Generic S3 error: request failed",
        Some(Box::new(Nested("Generic S3 error: connection refused", None))),
    );
    assert_eq!(error_chain(&error), "Generic S3 error: request failed: connection refused");
}

#[test]
fn mistyped_urls_are_not_folders() {
    for url in ["s3:/fleet/lab", "file:x", "s3//fleet/lab", "S3:fleet", "memory:"] {
        let error = parse_address(url).unwrap_err().to_string();
        assert!(error.contains("a malformed URL"), "{url}: {error}");
    }
    assert_eq!(parse_address("s3x/lab").unwrap(), Location::Local(PathBuf::from("s3x/lab")));
    assert!(is_folder_marker("") && is_folder_marker("lab2/") && !is_folder_marker("store.json"));
}

#[test]
fn masking_touches_only_the_credentials() {
    let secrets = vec!["a".to_string(), "hunter2pass".to_string()];
    let text = "error sending request for url (http://AKIDUSER:hunter2pass@127.0.0.1:1/lab/x): key a after lab";
    let masked = mask(text, &secrets);
    assert_eq!(masked, "error sending request for url (http://***@127.0.0.1:1/lab/x): key *** after lab");
    let settings =
        S3Settings { endpoint: Some("http://AKIDUSER:hunter2pass@127.0.0.1:1".into()), ..S3Settings::default() };
    assert_eq!(settings.secrets(), ["AKIDUSER", "hunter2pass"]);
    assert!(!format!("{settings:?}").contains("hunter2pass"));
}

#[test]
fn reasons_are_one_short_line_without_secrets() {
    let text = "Generic S3 error: Error performing PUT http://h/b/k in 2ms - Server returned non-2xx status code: \
                403 Forbidden: <?xml version=\"1.0\"?>\n<Error><Code>InvalidAccessKeyId</Code>\n<Message>The key \
                AKIAEXAMPLE does not exist</Message><AWSAccessKeyId>AKIAEXAMPLE</AWSAccessKeyId></Error>";
    let reason = short_reason(text, &["AKIAEXAMPLE".to_string()]);
    assert_eq!(reason, "403 Forbidden: InvalidAccessKeyId: The key *** does not exist");
    let long = "word\n".repeat(500);
    let reason = short_reason(&long, &[]);
    assert!(!reason.contains('\n') && reason.chars().count() == MAX_REASON_CHARS + 3, "{reason}");
}

#[test]
fn settings_debug_hides_secrets() {
    let settings = S3Settings {
        access_key_id: Some("AKIAEXAMPLE".into()),
        secret_access_key: Some("hunter2".into()),
        session_token: Some("tok".into()),
        region: Some("eu-west-1".into()),
        endpoint: None,
        allow_http: false,
    };
    let debug = format!("{settings:?}");
    assert!(!debug.contains("AKIAEXAMPLE") && !debug.contains("hunter2") && !debug.contains("tok\""), "{debug}");
    assert!(debug.contains("eu-west-1"), "{debug}");
}
