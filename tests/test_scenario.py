"""The generated SUMO scenario: geometry from the config, cached by its hash."""

from __future__ import annotations

import sumolib

from replication.config import scenario_variant
from replication.sim.scenario import build_scenario


def test_network_matches_config(tmp_path) -> None:
    cfg = scenario_variant("paper")
    files = build_scenario(cfg, root=tmp_path)
    assert files.sumocfg.exists() and files.config_json.exists()
    net = sumolib.net.readNet(str(files.net))
    lengths = {e.getID(): e.getLength() for e in net.getEdges()}
    lanes = {e.getID(): e.getLaneNumber() for e in net.getEdges()}
    assert lengths == {"e_pre": 200.0, "e_main": 500.0, "e_drop": 300.0}
    assert lanes == {"e_pre": 3, "e_main": 3, "e_drop": 2}
    # the rightmost lane of the three-lane section ends at the lane drop
    main = net.getEdge("e_main")
    assert not main.getLane(0).getOutgoing()
    assert all(main.getLane(i).getOutgoing() for i in (1, 2))


def test_cache_by_config_hash(tmp_path) -> None:
    cfg = scenario_variant("paper")
    a = build_scenario(cfg, root=tmp_path)
    mtime = a.net.stat().st_mtime_ns
    b = build_scenario(cfg, root=tmp_path)
    assert a == b and b.net.stat().st_mtime_ns == mtime
    c = build_scenario(scenario_variant("paper", inflow=3000.0), root=tmp_path)
    assert c.folder != a.folder
    assert 'vehsPerHour="3000"' in c.routes.read_text()


def test_data_root_redirects_and_restores(tmp_path) -> None:
    from replication.sim.scenario import data_dir, data_root

    before = data_dir()
    with data_root(tmp_path / "other") as root:
        assert data_dir() == root == tmp_path / "other"
    assert data_dir() == before
    with data_root(None):
        assert data_dir() == before
