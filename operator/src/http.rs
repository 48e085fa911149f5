//! The browser console: one page, its state as JSON, the image, commands.
//!
//! ```text
//! GET  /                 the console page (console.html, built in)
//! GET  /api/state        ConsoleState::snapshot as JSON (the page polls it)
//! GET  /api/image.jpg    the left JPEG of the newest people frame
//! POST /api/command      {"action": "start_following" | "stop_following" | "e_stop" | "clear_e_stop"}
//! POST /api/enrol        {"run_id": "R", "frame_sequence": S, "person_index": I}: enrol whom the page showed, from that frame
//! ```

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;
use sf_shared::wire::CommandAction;

use crate::live::Shared;

const PAGE: &str = include_str!("console.html");

/// The console's routes.
pub fn router(shared: Shared) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/state", get(state))
        .route("/api/image.jpg", get(image))
        .route("/api/command", post(command))
        .route("/api/enrol", post(enrol))
        .with_state(shared)
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn state(State(shared): State<Shared>) -> Response {
    let snapshot = shared.lock().snapshot(sf_shared::monotonic_now());
    ([(header::CACHE_CONTROL, "no-store")], Json(snapshot)).into_response()
}

async fn image(State(shared): State<Shared>) -> Response {
    let found = shared
        .lock()
        .image()
        .map(|(sequence, jpeg)| (sequence, jpeg.to_vec()));
    match found {
        Some((sequence, jpeg)) => (
            [
                (header::CONTENT_TYPE, "image/jpeg".to_string()),
                (header::CACHE_CONTROL, "no-store".to_string()),
                (
                    header::HeaderName::from_static("x-frame-sequence"),
                    sequence.to_string(),
                ),
            ],
            jpeg,
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, "no frame received yet").into_response(),
    }
}

/// A button's command.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandRequest {
    action: ButtonAction,
}

/// What a button may ask for (enrolment goes through [`enrol`]).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ButtonAction {
    StartFollowing,
    StopFollowing,
    EStop,
    ClearEStop,
}

impl From<ButtonAction> for CommandAction {
    fn from(action: ButtonAction) -> Self {
        match action {
            ButtonAction::StartFollowing => CommandAction::StartFollowing,
            ButtonAction::StopFollowing => CommandAction::StopFollowing,
            ButtonAction::EStop => CommandAction::EStop,
            ButtonAction::ClearEStop => CommandAction::ClearEStop,
        }
    }
}

fn error(status: StatusCode, message: String) -> Response {
    (status, Json(json!({ "error": message }))).into_response()
}

async fn command(State(shared): State<Shared>, body: axum::body::Bytes) -> Response {
    let request: CommandRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(err) => return error(StatusCode::BAD_REQUEST, format!("bad command: {err}")),
    };
    let action = CommandAction::from(request.action);
    let name = crate::state::action_name(&action);
    match shared.send(action).await {
        Ok(()) => Json(json!({ "sent": name })).into_response(),
        Err(err) => error(StatusCode::SERVICE_UNAVAILABLE, err.to_string()),
    }
}

/// A click on a person.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EnrolRequest {
    /// The frame's run id, as text (the snapshot's `people.run_id`: a
    /// 64-bit id is past what a JavaScript number holds exactly).
    run_id: String,
    frame_sequence: u64,
    person_index: u32,
}

async fn enrol(State(shared): State<Shared>, body: axum::body::Bytes) -> Response {
    let request: EnrolRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(err) => return error(StatusCode::BAD_REQUEST, format!("bad enrolment: {err}")),
    };
    let Ok(run_id) = request.run_id.parse::<u64>() else {
        return error(
            StatusCode::BAD_REQUEST,
            format!("bad enrolment: run_id {:?} is not a u64", request.run_id),
        );
    };
    let action = shared
        .lock()
        .enrol_click(run_id, request.frame_sequence, request.person_index);
    match action {
        Ok(action) => match shared.send(action).await {
            Ok(()) => Json(json!({
                "sent": "enroll_target_in_frame",
                "frame_sequence": request.frame_sequence,
                "person_index": request.person_index,
            }))
            .into_response(),
            Err(err) => error(StatusCode::SERVICE_UNAVAILABLE, err.to_string()),
        },
        Err(err) => error(StatusCode::UNPROCESSABLE_ENTITY, err.to_string()),
    }
}
