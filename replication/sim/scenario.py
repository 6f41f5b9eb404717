"""Generate the lane-drop scenario's SUMO files from a :class:`ScenarioConfig`.

Every file is written by code (sumolib's XML document builder), never by hand, and the
network is built by SUMO's own ``netconvert`` from the eclipse-sumo package. The files are
cached under ``data/scenarios/<variant>-<hash>/`` where the hash is that of the config, so
a changed parameter gives a new folder and an unchanged one reuses the old.

Road (Sec. 4.1), positions in m from the start::

    0 ---- e_pre ---- 200 ---------- e_main ---------- 700 ----- e_drop ----- 1000
       preheat_lanes           main_lanes (3)             bottleneck_lanes (2)

netconvert drops the rightmost lane at the 3-to-2 node by itself; ``--default.junctions.radius
0`` keeps edge lengths equal to road positions.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from replication.config import ScenarioConfig, config_hash, to_json
from replication.io import repo_root, umask
from replication.sim.caches import record_scenario, scenario_ok

__all__ = ["ScenarioFiles", "EDGES", "PLATOON_ID", "HDV_TYPE", "PLATOON_TYPE", "EMISSION_CLASS",
           "build_scenario", "edge_offsets", "sumo_binary", "data_dir", "data_root",
           "figures_dir", "sim_end_time", "demand_periods"]

EDGES = ("e_pre", "e_main", "e_drop")
"""Edge ids in driving order."""
NODES = ("n_start", "n_main", "n_drop", "n_end")
PLATOON_ID = "platoon"
HDV_TYPE = "hdv"
PLATOON_TYPE = "platoon_t"
_VERSION = "4"  # bump when the generated files change for the same config
EMISSION_CLASS = "HBEFA4/PC_petrol_Euro-4"
"""SUMO emission class of every vehicle type (SUMO 1.28's default, written explicitly): the
fuel of the network evaluation comes from it (docs/assumptions.md A17)."""


@dataclass(frozen=True)
class ScenarioFiles:
    """Paths of a generated scenario."""

    folder: Path
    sumocfg: Path
    net: Path
    routes: Path
    config_json: Path


def data_dir() -> Path:
    """The project's ``data/`` folder (``REPLICATION_DATA`` overrides it)."""
    env = os.environ.get("REPLICATION_DATA")
    if env:
        return Path(env)
    return repo_root() / "data"


@contextlib.contextmanager
def data_root(path: str | Path | None) -> Iterator[Path]:
    """Within the block, :func:`data_dir` is ``path`` (``None``: unchanged); restored after.

    For reading another data folder's runs and tables (a test run's notebooks read the
    repository's committed ones while writing into their own folder). Process-wide.
    """
    if path is None:
        yield data_dir()
        return
    before = os.environ.get("REPLICATION_DATA")
    os.environ["REPLICATION_DATA"] = str(path)
    try:
        yield Path(path)
    finally:
        if before is None:
            os.environ.pop("REPLICATION_DATA", None)
        else:
            os.environ["REPLICATION_DATA"] = before


def figures_dir() -> Path:
    """The project's ``figures/`` folder (``REPLICATION_FIGURES`` overrides it)."""
    env = os.environ.get("REPLICATION_FIGURES")
    path = Path(env) if env else repo_root() / "figures"
    path.mkdir(parents=True, exist_ok=True)
    return path


def sumo_binary(name: str = "sumo") -> str:
    """Path of a SUMO binary (``sumo``, ``netconvert``, ...) from the eclipse-sumo package."""
    import sumo  # eclipse-sumo: provides SUMO_HOME inside site-packages

    path = Path(sumo.SUMO_HOME) / "bin" / name
    if not path.exists():
        raise FileNotFoundError(f"SUMO binary {name!r} not found under {sumo.SUMO_HOME}")
    return str(path)


def edge_offsets(cfg: ScenarioConfig) -> dict[str, float]:
    """Road position of the start of every edge, m."""
    return {"e_pre": 0.0, "e_main": cfg.preheat_length, "e_drop": cfg.bottleneck_position}


def sim_end_time(cfg: ScenarioConfig, time_limit: float) -> float:
    """Last time the demand runs: platoon departure plus a generous episode horizon, s."""
    return cfg.control_start_time + 3.0 * time_limit + 600.0


def _vtype_attrs(cfg: ScenarioConfig) -> dict[str, str]:
    return {
        "id": HDV_TYPE, "vClass": "passenger", "carFollowModel": "Krauss",
        "length": f"{cfg.hdv_length:g}", "minGap": f"{cfg.hdv_min_gap:g}",
        "maxSpeed": f"{cfg.speed_limit:g}", "accel": f"{cfg.hdv_accel:g}",
        "decel": f"{cfg.hdv_decel:g}", "sigma": f"{cfg.hdv_sigma:g}", "tau": f"{cfg.hdv_tau:g}",
        "speedDev": f"{cfg.hdv_speed_dev:g}",
        "lcCooperative": f"{cfg.hdv_lc_cooperative:g}", "lcSpeedGain": f"{cfg.hdv_lc_speed_gain:g}",
        "lcAssertive": f"{cfg.hdv_lc_assertive:g}", "lcPushy": f"{cfg.hdv_lc_pushy:g}",
        "lcStrategic": f"{cfg.hdv_lc_strategic:g}", "emissionClass": EMISSION_CLASS,
    }


def _demand_attrs(cfg: ScenarioConfig, rate: float | None = None) -> dict[str, str]:
    """The flow's departure attribute for ``rate`` veh/h (default ``cfg.inflow``): equally
    spaced (``vehsPerHour``) or Poisson."""
    rate = cfg.inflow if rate is None else rate
    if cfg.inflow_process == "poisson":
        return {"period": f"exp({rate / 3600.0:g})"}
    return {"vehsPerHour": f"{rate:g}"}


def demand_periods(cfg: ScenarioConfig, end: float) -> list[tuple[float, float, float]]:
    """The demand as ``(begin, end, veh/h)`` periods up to ``end`` (s): ``inflow`` throughout,
    or ``inflow`` before and after the peak's ``peak_inflow`` (issue 35); periods of zero
    length or demand are left out."""
    if cfg.peak_inflow > 0:
        b, e = min(cfg.peak_begin, end), min(cfg.peak_end, end)
        periods = [(0.0, b, cfg.inflow), (b, e, cfg.peak_inflow), (e, end, cfg.inflow)]
    else:
        periods = [(0.0, end, cfg.inflow)]
    return [(b, e, q) for b, e, q in periods if e > b and q > 0]


def _write_xml(path: Path, root: str, children: list[tuple[str, dict[str, str]]]) -> None:
    import sumolib.xml

    doc = sumolib.xml.create_document(root)
    for tag, attrs in children:
        doc.addChild(tag, attrs)
    path.write_text(doc.toXML())


def _write_sources(cfg: ScenarioConfig, folder: Path, time_limit: float) -> None:
    xs = (0.0, cfg.preheat_length, cfg.bottleneck_position, cfg.road_length)
    _write_xml(folder / "road.nod.xml", "nodes", [
        ("node", {"id": n, "x": f"{x:g}", "y": "0", "type": "priority"})
        for n, x in zip(NODES, xs, strict=True)])
    lanes = (cfg.preheat_lanes, cfg.main_lanes, cfg.bottleneck_lanes)
    _write_xml(folder / "road.edg.xml", "edges", [
        ("edge", {"id": e, "from": NODES[i], "to": NODES[i + 1], "numLanes": str(lanes[i]),
                  "speed": f"{cfg.speed_limit:g}", "priority": "1"})
        for i, e in enumerate(EDGES)])
    end = sim_end_time(cfg, time_limit)
    route = " ".join(EDGES)
    platoon_type = {
        "id": PLATOON_TYPE, "vClass": "passenger", "carFollowModel": "Krauss",
        "length": f"{cfg.platoon_length:g}", "minGap": f"{cfg.hdv_min_gap:g}",
        "maxSpeed": f"{cfg.speed_limit:g}", "accel": f"{cfg.platoon_accel:g}",
        "decel": f"{cfg.platoon_decel:g}", "emergencyDecel": f"{max(cfg.platoon_decel, 9.0):g}",
        "sigma": f"{cfg.hdv_sigma:g}", "tau": f"{cfg.hdv_tau:g}", "speedFactor": "1",
        "speedDev": "0", "color": "1,0,0", "emissionClass": EMISSION_CLASS,
    }
    children: list[tuple[str, dict[str, str]]] = [
        ("vType", _vtype_attrs(cfg)),
        ("vType", platoon_type),
        ("route", {"id": "r0", "edges": route}),
        ("vehicle", {"id": PLATOON_ID, "type": PLATOON_TYPE, "route": "r0",
                     "depart": f"{cfg.control_start_time:g}",
                     "departLane": cfg.platoon_depart_lane,
                     "departSpeed": "max", "departPos": "base"}),
    ]
    for k, (begin, stop, rate) in enumerate(demand_periods(cfg, end)):
        # the first flow keeps the id "hdv" (vehicles hdv.0, hdv.1, ...) of the roads
        # without a peak; the peak's and the one after it are hdv1, hdv2
        children.append(("flow", {"id": "hdv" if k == 0 else f"hdv{k}", "type": HDV_TYPE,
                                  "route": "r0", "begin": f"{begin:g}", "end": f"{stop:g}",
                                  **_demand_attrs(cfg, rate), "departLane": cfg.depart_lane,
                                  "departSpeed": cfg.depart_speed}))
    # SUMO wants vehicles and flows sorted by departure time
    children.sort(key=lambda c: float(c[1]["begin"]) if c[0] == "flow"
                  else float(c[1].get("depart", -1)))
    _write_xml(folder / "road.rou.xml", "routes", children)


def _netconvert(folder: Path) -> None:
    cmd = [sumo_binary("netconvert"), "--node-files", "road.nod.xml", "--edge-files",
           "road.edg.xml", "--output-file", "road.net.xml", "--no-turnarounds", "true",
           "--default.junctions.radius", "0", "--no-warnings", "true", "--seed", "0"]
    proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"netconvert failed ({proc.returncode}): {proc.stderr.strip()}")


def _write_sumocfg(cfg: ScenarioConfig, folder: Path, time_limit: float) -> None:
    import sumolib.xml

    doc = sumolib.xml.create_document("configuration")
    inp = doc.addChild("input")
    inp.addChild("net-file", {"value": "road.net.xml"})
    inp.addChild("route-files", {"value": "road.rou.xml"})
    t = doc.addChild("time")
    t.addChild("begin", {"value": "0"})
    t.addChild("end", {"value": f"{sim_end_time(cfg, time_limit):g}"})
    t.addChild("step-length", {"value": f"{cfg.dt:g}"})
    proc = doc.addChild("processing")
    proc.addChild("time-to-teleport", {"value": "-1"})
    proc.addChild("collision.action", {"value": "warn"})
    proc.addChild("default.speeddev", {"value": f"{cfg.hdv_speed_dev:g}"})
    rnd = doc.addChild("random_number")
    rnd.addChild("seed", {"value": str(cfg.seed)})
    rep = doc.addChild("report")
    rep.addChild("no-step-log", {"value": "true"})
    rep.addChild("no-warnings", {"value": "true"})
    rep.addChild("duration-log.disable", {"value": "true"})
    (folder / "road.sumocfg").write_text(doc.toXML())


def build_scenario(cfg: ScenarioConfig, time_limit: float = 400.0,
                   root: Path | None = None) -> ScenarioFiles:
    """Write the scenario's SUMO files (cached by the config's hash) and return their paths.

    Args:
        cfg: the scenario.
        time_limit: episode length in steps, to size the demand's duration.
        root: folder holding the cache (default ``data/scenarios``).

    Returns:
        Paths of the ``.sumocfg`` and the files it names; the folder also holds
        ``scenario.json``, the config that generated it.
    """
    root = Path(root) if root is not None else data_dir() / "scenarios"
    key = config_hash({"cfg": to_json(cfg), "time_limit": time_limit, "v": _VERSION})
    folder = root / f"{cfg.variant}-{key}"
    files = ScenarioFiles(folder=folder, sumocfg=folder / "road.sumocfg",
                          net=folder / "road.net.xml", routes=folder / "road.rou.xml",
                          config_json=folder / "scenario.json")
    if scenario_ok(folder, to_json(cfg)):  # complete, undamaged (hashes.json) and this config
        return files
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=root))
    try:
        os.chmod(tmp, 0o777 & ~umask())  # a plain mkdir's permissions, not mkdtemp's 0700
        _write_sources(cfg, tmp, time_limit)
        _netconvert(tmp)
        _write_sumocfg(cfg, tmp, time_limit)
        (tmp / "scenario.json").write_text(to_json(cfg))
        record_scenario(tmp)
        if folder.exists():  # damaged: set aside (its warm-up states are checked on their own)
            if (folder / "warmup").is_dir():
                os.replace(folder / "warmup", tmp / "warmup")
            aside = root / f".damaged-{folder.name}-{os.getpid()}"
            os.replace(folder, aside)
            shutil.rmtree(aside, ignore_errors=True)
        try:
            os.replace(tmp, folder)  # atomic: a folder is complete or absent
        except OSError:  # another process built it first
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return files
