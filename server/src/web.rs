//! The operator's web page (`web-ui/`), built by `build.rs` and embedded in the binary: served
//! at `/` (and every other path outside the API that names no file, so the page's own routes
//! such as `/sessions` load it too) with the right content types, hashed assets cached for
//! good, `index.html` never cached, and a strict Content-Security-Policy: scripts, styles,
//! images and connections from this server only, nothing inline, no framing.

use axum::http::{HeaderValue, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};

/// The built page. Empty when the server was built without Node.js.
#[derive(rust_embed::Embed)]
#[folder = "$OUT_DIR/web-ui"]
#[allow_missing = true]
struct Page;

/// The policy every page answer carries.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self'; \
    style-src 'self'; img-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; \
    frame-ancestors 'none'; form-action 'self'";

/// The policy of the interactive API at `/docs` (Swagger UI): the page's, with the `data:`
/// images its style sheet draws its icons with and the `<style>` element its script adds.
/// Scripts stay its own files only.
pub const DOCS_CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self'; \
    style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; \
    object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

/// Assets whose names carry their content's hash (Vite's `assets/` folder).
const HASHED_ASSETS: &str = "assets/";

/// What `/` says when the page was not built into this binary.
const NOT_BUILT: &str = "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">\
<title>MSMR: page not built</title></head><body><h1>The operator page is not in this build</h1>\
<p>This msmr-server was built without Node.js, so its web page is missing. The HTTP API works \
(see <a href=\"/docs\">/docs</a>).</p><p>To get the page: install Node.js 20 and npm, then \
rebuild the server (<code>cargo build --release -p server</code>): its build script runs \
<code>npm ci</code> and <code>npm run build</code> in <code>web-ui/</code>.</p></body></html>";

/// Whether the page is in this binary.
pub fn built() -> bool {
    Page::get("index.html").is_some()
}

/// Serves `uri`'s file of the page, `index.html` for a path that names none, or `None` for a
/// path that is not the page's (the API's 404 answers it then).
pub fn serve(uri: &Uri) -> Option<Response> {
    let path = uri.path().trim_start_matches('/');
    if path.starts_with("api/") || path == "api" {
        return None;
    }
    if let Some(file) = (!path.is_empty()).then(|| Page::get(path)).flatten() {
        let cache = if path.starts_with(HASHED_ASSETS) {
            "public, max-age=31536000, immutable"
        } else {
            "no-cache"
        };
        let mime = file.metadata.mimetype().to_owned();
        return Some(answer(StatusCode::OK, &mime, cache, file.data.into_owned()));
    }
    // A path with an extension names a file that is not there.
    if path
        .rsplit('/')
        .next()
        .is_some_and(|last| last.contains('.'))
    {
        return None;
    }
    Some(match Page::get("index.html") {
        Some(index) => answer(
            StatusCode::OK,
            "text/html; charset=utf-8",
            "no-cache",
            index.data.into_owned(),
        ),
        None => answer(
            StatusCode::OK,
            "text/html; charset=utf-8",
            "no-cache",
            NOT_BUILT.as_bytes().to_vec(),
        ),
    })
}

fn answer(status: StatusCode, mime: &str, cache: &'static str, body: Vec<u8>) -> Response {
    let mut response = (status, body).into_response();
    let headers = response.headers_mut();
    if let Ok(mime) = HeaderValue::from_str(mime) {
        headers.insert(header::CONTENT_TYPE, mime);
    }
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    protect(headers, CONTENT_SECURITY_POLICY);
    response
}

/// What every answer of Swagger UI at `/docs` carries besides its own headers: its policy, no
/// type sniffing, no referrer.
pub async fn protect_docs(mut response: Response) -> Response {
    protect(response.headers_mut(), DOCS_CONTENT_SECURITY_POLICY);
    response
}

fn protect(headers: &mut axum::http::HeaderMap, policy: &'static str) {
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(policy),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(path: &str) -> Option<Response> {
        serve(&path.parse().expect("uri"))
    }

    #[test]
    fn api_paths_and_missing_files_are_not_the_page() {
        assert!(get("/api/robots").is_none());
        assert!(get("/api").is_none());
        assert!(get("/nope.js").is_none());
    }

    #[test]
    fn the_page_and_its_routes_are_html_under_the_policy_and_never_cached() {
        for path in ["/", "/sessions", "/sessions/sim-1-20260101T000000Z"] {
            let response = get(path).expect("served");
            let headers = response.headers();
            assert_eq!(response.status(), StatusCode::OK);
            assert_eq!(headers[header::CONTENT_TYPE], "text/html; charset=utf-8");
            assert_eq!(headers[header::CACHE_CONTROL], "no-cache");
            assert_eq!(
                headers[header::CONTENT_SECURITY_POLICY],
                CONTENT_SECURITY_POLICY
            );
        }
    }

    #[test]
    fn hashed_assets_are_cached_for_good_with_their_type() {
        let Some(asset) = Page::iter().find(|f| f.starts_with(HASHED_ASSETS) && f.ends_with(".js"))
        else {
            // Built without Node.js: nothing to serve, and `/` says how to build it.
            assert!(!built());
            return;
        };
        let response = get(&format!("/{asset}")).expect("served");
        let headers = response.headers();
        assert_eq!(
            headers[header::CACHE_CONTROL],
            "public, max-age=31536000, immutable"
        );
        assert_eq!(headers[header::CONTENT_TYPE], "text/javascript");
    }
}
