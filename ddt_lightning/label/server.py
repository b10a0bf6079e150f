"""The labelling page's web app (Flask): the page, its JSON API and the snippets' media.

Every answer is committed to the store before the response that carries the next pair is sent. With a token,
every request must carry it (``?token=`` or the ``X-Token`` header); one without it gets 401. Bad requests get a
4xx with a one-line ``{"error": ...}`` and leave the store unchanged.
"""

from __future__ import annotations

import hmac
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any

from flask import Flask, Response, jsonify, request

from ddt_lightning.label.render import Domain, MediaCache
from ddt_lightning.label.store import AnswerError, LabelStore, StoredPair, check_labeller

AHEAD = 8  # pairs rendered ahead of the one a labeller sees (the page prefetches the first 3 of them)


@dataclass(frozen=True)
class FinishedPage:
    """What the page shows once every pair is answered: a sentence, the commands to run next, and how often it
    asks again for new pairs (``None``: never; an online round adds its pairs to a store that is being served)."""

    text: str
    commands: str = ""
    poll_seconds: float | None = None


def page_html() -> str:
    """The page: plain HTML, CSS and JavaScript, no build step and nothing from the network."""
    return resources.files("ddt_lightning.label").joinpath("page.html").read_text()


def create_app(store: LabelStore, domain: Domain, finished: FinishedPage, token: str | None = None) -> Flask:
    """The app serving ``store``; ``finished`` is what the page shows once every pair is answered."""
    app = Flask("ddt_lightning.label")
    media = MediaCache(lambda: store.pool, domain)
    app.extensions["ddt_media"] = media

    @app.before_request
    def require_token() -> Any:
        if token is None:
            return None
        given = request.args.get("token") or request.headers.get("X-Token") or ""
        if not hmac.compare_digest(given, token):
            return jsonify(error="token must be the server's --token but got none or another."), 401
        return None

    @app.errorhandler(AnswerError)
    def refused(error: AnswerError) -> Any:
        return jsonify(error=str(error)), error.status

    @app.errorhandler(404)
    def not_found(error: Any) -> Any:
        return jsonify(error=f"path must be one of the page's but got {request.path!r}."), 404

    @app.errorhandler(405)
    def wrong_method(error: Any) -> Any:
        return jsonify(error=f"method must be one that {request.path} takes but got {request.method}."), 405

    def pair_json(pair: StoredPair, index: int | None = None) -> dict[str, Any]:
        pool = store.pool
        sides = []
        for side, (trajectory, start, length) in enumerate(pair.sides):
            states = pool.states[pool.state_index[trajectory, start:start + length]]
            features = states.reshape(length, -1).tolist() if len(pool.state_shape) == 1 else None
            url = f"media/{pair.id}/{side}" if domain.media_type is not None else None
            sides.append({"media": url, "features": features})
        return {"id": pair.id, "index": index, "sides": sides, "feature_names": list(pool.feature_names)}

    def state(labeller: str) -> dict[str, Any]:
        upcoming = store.next_pairs(labeller, 1 + AHEAD)
        media.ahead([side for pair in upcoming for side in pair.sides])
        done, total = store.progress(labeller)
        return {"labeller": labeller, "answered": done, "total": total,
                "pair": pair_json(upcoming[0], done + 1) if upcoming else None,
                "upcoming": [pair_json(pair) for pair in upcoming[1:4]], "finished": asdict(finished)}

    def body() -> dict[str, Any]:
        payload = request.get_json(silent=True)
        if not isinstance(payload, dict):
            raise AnswerError(400, "request must be a JSON object but got "
                              f"{request.get_data(as_text=True)[:60]!r}.")
        return payload

    @app.get("/")
    def page() -> Response:
        return Response(page_html(), mimetype="text/html")

    @app.get("/api/state")
    def get_state() -> Any:
        return jsonify(state(check_labeller(request.args.get("labeller"))))

    @app.post("/api/answer")
    def answer() -> Any:
        payload = body()
        store.answer(payload.get("pair"), payload.get("labeller"), payload.get("answer"))
        return jsonify(state(check_labeller(payload["labeller"])))

    @app.post("/api/edit")
    def edit() -> Any:
        payload = body()
        store.answer(payload.get("pair"), payload.get("labeller"), payload.get("answer"), replace=True)
        return jsonify(state(check_labeller(payload["labeller"])))

    @app.post("/api/undo")
    def undo() -> Any:
        labeller = check_labeller(body().get("labeller"))
        if store.undo(labeller) is None:
            raise AnswerError(409, f"labeller must be one with an answer to take back but got {labeller!r}.")
        return jsonify(state(labeller))

    @app.get("/api/answers")
    def answers() -> Any:
        labeller = check_labeller(request.args.get("labeller"))
        return jsonify(answers=[{"pair": pair, "answer": given} for pair, _, given, _ in store.answers(labeller)])

    @app.get("/media/<int:pair_id>/<int:side>")
    def snippet_media(pair_id: int, side: int) -> Any:
        if domain.media_type is None or side not in (0, 1):
            raise AnswerError(404, f"media must be side 0 or 1 of a pair with media but got {pair_id}/{side}.")
        pair = store.pair(pair_id)
        response = Response(media.get(pair.sides[side]), mimetype=domain.media_type)
        response.headers["Cache-Control"] = "private, max-age=86400, immutable"
        return response

    return app
