"""A thin web layer over :mod:`phalanx.plan`: every request body is validated with the same
Pydantic models the TOML files use (:class:`~phalanx.scenario.model.Scenario`); errors come
back as JSON ``{"error": ...}`` with a 4xx status, never a traceback; files are written only
inside the output folder given at start.

Long work (suggest, Monte Carlo) runs in a background thread as a *job* whose progress the
page polls.
"""

from __future__ import annotations

import re
import threading
import time
import uuid
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from phalanx.errors import PhalanxError
from phalanx.scenario.model import RoverConfig, Scenario, StrictModel

MAX_WEB_RUNS = 300
FILENAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\.toml$")


class PredictRequest(StrictModel):
    scenario: Scenario
    draws: int = Field(4, ge=0, le=16)
    seed: int = Field(0, ge=0)


class SuggestRequest(StrictModel):
    scenario: Scenario
    anchors: int = Field(0, ge=0, le=50)
    add_nodes: int = Field(0, ge=0, le=10)
    drive: bool = False
    move_targets: bool = False
    budget_m: float | None = Field(None, gt=0.0)
    rover_weight: float = Field(0.0, ge=0.0)
    max_evals: int = Field(60, ge=8, le=2000)
    seed: int = Field(0, ge=0)


class MonteCarloRequest(StrictModel):
    scenario: Scenario
    runs: int = Field(50, ge=1, le=MAX_WEB_RUNS)
    seed: int = Field(0, ge=0)


class TomlRequest(StrictModel):
    toml: str = Field(max_length=1_000_000)


class SaveRequest(StrictModel):
    scenario: Scenario
    filename: str = Field(pattern=FILENAME.pattern)


class Job:
    """A background computation with a progress fraction and a result or an error."""

    def __init__(self, kind: str) -> None:
        self.id = uuid.uuid4().hex[:12]
        self.kind = kind
        self.stage = "queued"
        self.fraction = 0.0
        self.result: dict[str, Any] | None = None
        self.error: str | None = None
        self.status: Literal["running", "done", "failed"] = "running"

    def progress(self, stage: str, fraction: float) -> None:
        self.stage, self.fraction = stage, float(fraction)

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "status": self.status, "stage": self.stage,
                "fraction": self.fraction, "result": self.result, "error": self.error}


def blank_scenario() -> Scenario:
    """Where a new plan starts: a 40 m straight drive, no nodes."""
    return Scenario(name="new-plan", rover=RoverConfig(waypoints_m=[(40.0, 0.0)]))


def scenario_payload(scenario: Scenario) -> dict[str, Any]:
    """The scenario as the page edits it (world targets, JSON)."""
    from phalanx.plan.suggest import with_world_targets

    return {"scenario": with_world_targets(scenario).model_dump(mode="json"),
            "comm_range_m": scenario.ranging.comm_range_m}


def terrain_payload(scenario: Scenario, seed: int = 0) -> dict[str, Any]:
    """The ground the page draws under the plan: ``{"terrain": None}`` on flat ground, else
    the hillshade with contours as a PNG data URL and its extent (m). A synthetic terrain
    without a fixed seed is the one of the prediction's first geometry draw."""
    import base64
    import io

    import numpy as np
    from matplotlib.figure import Figure

    from phalanx.plots.terrain import plot_terrain
    from phalanx.simulation.terrain import scenario_terrain

    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    terrain = scenario_terrain(scenario, rng)
    if terrain is None:
        return {"terrain": None}
    x_min, x_max, y_min, y_max = terrain.extent_m
    dx, dy = terrain.spacing_m
    extent = [x_min - dx / 2, x_max + dx / 2, y_min - dy / 2, y_max + dy / 2]
    width_in = 8.0
    fig = Figure(figsize=(width_in, width_in * (extent[3] - extent[2]) / (extent[1] - extent[0])))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    plot_terrain(ax, terrain)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_axis_off()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    heights = terrain.heights_m
    return {"terrain": {
        "png": "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode(),
        "extent_m": [float(v) for v in extent],
        "height_range_m": [float(heights.min()), float(heights.max())],
    }}


def _checked(scenario: Scenario, source: str) -> Scenario:
    """The checks a scenario file gets on loading that need the planned drive (launch
    targets within the launcher's reach): :class:`ConfigError` naming ``source``."""
    from phalanx.plan.prediction import check_one_rover
    from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive

    check_one_rover(scenario)
    plan = plan_drive(scenario.rover)
    launch_targets(scenario, plan, launch_steps(scenario, plan), source)
    return scenario


def create_app(out_dir: Path, initial: Scenario | None = None) -> Any:
    """The FastAPI application; ``out_dir`` is the only folder it writes to."""
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
    from starlette.exceptions import HTTPException

    from phalanx.plan.prediction import predict
    from phalanx.plan.suggest import suggest
    from phalanx.plan.toml import scenario_toml
    from phalanx.plan.verify import monte_carlo
    from phalanx.scenario.loader import builtin_scenario_names, load_scenario, validate_mapping

    out_dir = Path(out_dir).resolve()
    static = resources.files("phalanx.plan.web") / "static"
    jobs: dict[str, Job] = {}
    app = FastAPI(title="phalanx planner", docs_url=None, redoc_url=None, openapi_url=None)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        return JSONResponse({"error": "invalid request", "problems": problems[:20]},
                            status_code=422)

    @app.exception_handler(PhalanxError)
    async def _phalanx(_: Request, exc: PhalanxError) -> JSONResponse:
        return JSONResponse({"error": str(exc)}, status_code=400)

    @app.exception_handler(HTTPException)
    async def _http(_: Request, exc: HTTPException) -> JSONResponse:
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code)

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"error": f"internal error: {type(exc).__name__}"}, status_code=500)

    @app.get("/")
    def index() -> FileResponse:
        with resources.as_file(static / "index.html") as path:
            return FileResponse(path)

    @app.get("/static/{name}")
    def asset(name: str) -> FileResponse:
        if name not in ("app.js", "style.css"):
            raise HTTPException(404, f"no asset '{name}'")
        with resources.as_file(static / name) as path:
            return FileResponse(path)

    @app.get("/api/scenarios")
    def scenarios() -> dict[str, Any]:
        return {"builtin": builtin_scenario_names(), "initial": initial is not None}

    @app.get("/api/scenario/{name}")
    def scenario(name: str) -> dict[str, Any]:
        if name == "initial" and initial is not None:
            return scenario_payload(initial)
        if name == "blank":
            return scenario_payload(blank_scenario())
        if name not in builtin_scenario_names():
            raise HTTPException(404, f"no built-in scenario '{name}'")
        return scenario_payload(load_scenario(name))

    @app.post("/api/open")
    def open_toml(req: TomlRequest) -> dict[str, Any]:
        import tomllib

        try:
            data = tomllib.loads(req.toml)
        except tomllib.TOMLDecodeError as exc:
            raise HTTPException(400, f"not valid TOML: {exc}") from None
        return scenario_payload(_checked(validate_mapping(Scenario, data, "uploaded file"),
                                         "uploaded file"))

    @app.post("/api/predict")
    def predict_plan(req: PredictRequest) -> dict[str, Any]:
        start = time.perf_counter()
        _checked(req.scenario, "plan")
        pred = predict(req.scenario, draws=req.draws, seed=req.seed)
        return {**pred.as_dict(), "server_s": time.perf_counter() - start}

    @app.post("/api/terrain")
    def terrain_image(req: PredictRequest) -> dict[str, Any]:
        return terrain_payload(req.scenario, req.seed)

    @app.post("/api/toml")
    def to_toml(req: PredictRequest) -> PlainTextResponse:
        return PlainTextResponse(scenario_toml(req.scenario), media_type="application/toml")

    @app.post("/api/save")
    def save(req: SaveRequest) -> dict[str, Any]:
        from phalanx.io.atomic import atomic_write_bytes

        path = (out_dir / req.filename).resolve()
        if path.parent != out_dir:
            raise HTTPException(400, "filename must name a file in the output folder")
        atomic_write_bytes(path, scenario_toml(req.scenario).encode())
        return {"written": str(path)}

    def start(kind: str, work: Any) -> dict[str, Any]:
        job = Job(kind)
        jobs[job.id] = job

        def run() -> None:
            try:
                job.result = work(job)
                job.status = "done"
                job.fraction = 1.0
            except PhalanxError as exc:
                job.error, job.status = str(exc), "failed"
            except Exception as exc:  # noqa: BLE001 - reported to the page, not raised
                job.error, job.status = f"internal error: {type(exc).__name__}", "failed"

        threading.Thread(target=run, daemon=True).start()
        return job.as_dict()

    @app.post("/api/suggest")
    def suggest_plan(req: SuggestRequest) -> dict[str, Any]:
        _checked(req.scenario, "plan")

        def work(job: Job) -> dict[str, Any]:
            res = suggest(req.scenario, anchors=req.anchors, add_nodes=req.add_nodes,
                          drive=req.drive, budget_m=req.budget_m, rover_weight=req.rover_weight,
                          move_targets=req.move_targets, seed=req.seed,
                          max_evals=req.max_evals, progress=job.progress)
            return {**scenario_payload(res.scenario), "log": res.log,
                    "objective_before_m": res.objective_before,
                    "objective_after_m": res.objective_after}

        return start("suggest", work)

    @app.post("/api/montecarlo")
    def montecarlo(req: MonteCarloRequest) -> dict[str, Any]:
        _checked(req.scenario, "plan")

        def work(job: Job) -> dict[str, Any]:
            mc = monte_carlo(req.scenario, req.runs, seed=req.seed,
                             progress=lambda i, n: job.progress("monte carlo", i / n))
            return {"runs": mc.runs,
                    "node_rmse": None if mc.node is None else mc.node.as_dict(),
                    "rover_rmse": mc.rover.as_dict()}

        return start("montecarlo", work)

    @app.get("/api/jobs/{job_id}")
    def job_status(job_id: str) -> dict[str, Any]:
        job = jobs.get(job_id)
        if job is None:
            raise HTTPException(404, f"no job '{job_id}'")
        return job.as_dict()

    return app


def serve(out_dir: Path, initial: Scenario | None, host: str, port: int) -> None:
    """Run the app with uvicorn until interrupted (after one small prediction, so that the
    compiled kernels are loaded before the first edit)."""
    import uvicorn

    from phalanx.plan.prediction import predict
    from phalanx.scenario.model import NodePlan

    warm = blank_scenario()
    predict(warm.model_copy(update={"nodes": [NodePlan(launch_at_s=0.0, range_m=5.0,
                                                       azimuth_deg=90.0)]}), draws=1)

    uvicorn.run(create_app(out_dir, initial), host=host, port=port, log_level="warning")
