"""The robot objective's choice on hand-made sweep rows: a setting that lowers near-range recall is never chosen,
however many phantoms it cuts; none eligible means SW off, said so; among the eligible, the fewest phantoms (or,
by ``prefer = "recall"``, the highest recall)."""
import pytest

from ascsw.errors import AscswError
from ascsw.evaluation.objective import Objective, choose_sw, verdict

METRIC = "phantom_cells_per_frame"


def scores(recall, phantoms):
    """Obstacle scores of one SW setting: per-sequence recall within 2 m and phantom cells per frame, pooled as
    their means (the sequences weigh the same here)."""
    return {"near_recall": sum(recall) / len(recall), METRIC: sum(phantoms) / len(phantoms),
            "per_sequence": [{"near_recall": r, METRIC: p} for r, p in zip(recall, phantoms)]}


def row(window, recall, phantoms, tolerance=2, kernel=(1, 1)):
    return {"kernel": list(kernel), "window": window, "tolerance": tolerance, "match_distance": None,
            "miou": 0.5, "per_sequence": [{"miou": 0.5, "frames": 10}] * len(recall),
            "obstacles": scores(recall, phantoms)}


OFF = {"miou": 0.5, "per_sequence": [{"miou": 0.5, "frames": 10}] * 5,
       "obstacles": scores([0.9, 0.8, 0.95, 0.85, 0.9], [10, 12, 8, 9, 11])}


def test_a_setting_that_lowers_near_recall_is_never_chosen_however_many_phantoms_it_cuts():
    rows = [row(5, [0.8, 0.7, 0.85, 0.75, 0.8], [0, 0, 0, 0, 0]),  # every phantom gone, recall down everywhere
            row(15, [0.9, 0.8, 0.95, 0.85, 0.9], [8, 10, 7, 8, 9])]  # recall kept, phantoms cut on each
    choice = choose_sw(rows, OFF, Objective())
    assert choice["sw"] == {"kernel": [1, 1], "window": 15, "tolerance": 2}
    assert choice["eligible"] == 1 and choice["considered"] == 2
    v = verdict(OFF["obstacles"], rows[0]["obstacles"], Objective())
    assert not v["eligible"] and v["reasons"][0].startswith("lowers recall within 2 m")


def test_none_eligible_is_sw_off_and_says_why():
    rows = [row(5, [0.8, 0.7, 0.85, 0.75, 0.8], [0, 0, 0, 0, 0]),  # lowers recall
            row(15, [0.9, 0.8, 0.95, 0.85, 0.9], [10, 12, 8, 9, 11]),  # cuts nothing
            row(25, [0.9, 0.8, 0.95, 0.85, 0.9], [11, 11, 7, 10, 10])]  # cuts on some, adds on others
    choice = choose_sw(rows, OFF, Objective())
    assert choice["sw"] is None and choice["row"] is None and choice["eligible"] == 0
    assert choice["note"] == ("SW off: none of the 3 SW settings meets the objective (1 lower recall within 2 m, 2 do "
                              "not surely cut phantom_cells_per_frame)")


def test_by_default_the_fewest_phantoms_win_then_the_higher_recall_then_the_shorter_window():
    keep = [0.9, 0.8, 0.95, 0.85, 0.9]
    rows = [row(15, keep, [8, 9, 7, 8, 9]), row(35, keep, [5, 6, 4, 5, 6]),  # both keep recall: 35 cuts more
            row(5, [0.92, 0.82, 0.95, 0.86, 0.9], [9, 11, 7, 8, 10])]  # recall a little up, fewest cut
    choice = choose_sw(rows, OFF, Objective())
    assert choice["sw"]["window"] == 35 and choice["rule"].startswith("minimise phantom_cells_per_frame subject to")
    # the same phantoms: the higher recall, then the shorter window (less lag)
    up = [0.91, 0.8, 0.95, 0.85, 0.9]
    assert choose_sw(rows + [row(55, up, [5, 6, 4, 5, 6])], OFF, Objective())["sw"]["window"] == 55
    assert choose_sw(rows + [row(55, keep, [5, 6, 4, 5, 6])], OFF, Objective())["sw"]["window"] == 35


def test_prefer_recall_takes_the_highest_recall_then_fewer_phantoms_then_the_shorter_window():
    keep = [0.9, 0.8, 0.95, 0.85, 0.9]
    recall = Objective(prefer="recall")
    rows = [row(35, keep, [5, 6, 4, 5, 6]), row(15, keep, [8, 9, 7, 8, 9]),
            row(5, [0.92, 0.82, 0.95, 0.86, 0.9], [9, 11, 7, 8, 10])]  # recall a little up, fewest cut
    choice = choose_sw(rows, OFF, recall)
    assert choice["sw"]["window"] == 5 and choice["rule"].startswith("maximise cable recall within 2 m subject to")
    rows = rows[:2] + [row(55, keep, [5, 6, 4, 5, 6])]
    assert choose_sw(rows, OFF, recall)["sw"]["window"] == 35  # the same scores: less lag
    with pytest.raises(AscswError, match="objective prefer 'most' unknown; valid: fewer_phantoms, recall"):
        Objective.from_table({"prefer": "most"})
    assert recall.to_dict()["prefer"] == "recall" and Objective().to_dict()["prefer"] == "fewer_phantoms"


def test_a_profile_with_an_unknown_prefer_is_refused_naming_the_key(tmp_path):
    from ascsw.profiles import PROFILE_DIR, load_profile

    path = tmp_path / "p.toml"
    path.write_text((PROFILE_DIR / "host.toml").read_text().replace('prefer = "fewer_phantoms"', 'prefer = "most"'))
    with pytest.raises(AscswError, match="objective.prefer must be one of fewer_phantoms, recall, got 'most'"):
        load_profile(str(path))


def test_a_pooled_loss_beyond_the_allowance_or_a_cap_on_phantoms_rules_a_setting_out():
    # recall down by 0.02 on one sequence only: its interval reaches zero, but the pooled loss is 0.004
    small = row(15, [0.88, 0.8, 0.95, 0.85, 0.9], [8, 10, 7, 8, 9])
    assert verdict(OFF["obstacles"], small["obstacles"], Objective())["eligible"]
    strict = Objective(recall_loss_max=0.001)
    v = verdict(OFF["obstacles"], small["obstacles"], strict)
    assert not v["eligible"] and "more than 0.001" in v["reasons"][0]
    capped = Objective(max_phantom=5.0)
    v = verdict(OFF["obstacles"], small["obstacles"], capped)
    assert not v["eligible"] and v["reasons"] == ["phantom_cells_per_frame 8.4 above 5"]


def test_settings_whose_vote_cannot_drop_anything_are_not_sw():
    rows = [row(5, [0.9, 0.8, 0.95, 0.85, 0.9], [8, 10, 7, 8, 9], tolerance=4)]  # tolerance >= window - 1
    choice = choose_sw(rows, OFF, Objective())
    assert choice["considered"] == 0 and choice["sw"] is None


def test_the_iou_objective_is_the_surest_miou_gain():
    rows = [dict(row(5, [0.9] * 5, [1] * 5), miou=0.52, per_sequence=[{"miou": 0.52, "frames": 10}] * 5),
            dict(row(15, [0.9] * 5, [1] * 5), miou=0.6,
                 per_sequence=[{"miou": m, "frames": 10} for m in (0.9, 0.45, 0.45, 0.45, 0.45)])]
    choice = choose_sw(rows, OFF, Objective(kind="iou"))
    assert choice["sw"]["window"] == 5 and choice["eligible"] is None  # gains on all five, not a lot on one


def test_the_robot_objective_needs_obstacle_metrics():
    with pytest.raises(AscswError, match="needs obstacle metrics"):
        choose_sw([row(15, [0.9] * 5, [1] * 5)], {**OFF, "obstacles": None}, Objective())


@pytest.mark.parametrize("table, words", [
    ({"kind": "pixels"}, "objective kind 'pixels' unknown; valid: robot, iou"),
    ({"phantom_metric": "ghosts"}, "phantom_metric 'ghosts' unknown"),
    ({"max_phantom": -1}, "max_phantom must be a finite number >= 0"),
    ({"tolerance_m": 0}, "tolerance_m must be a positive number of metres"),
    ({"bands_m": [0, 3, 2]}, "bands must be increasing"),
    ({"window": 5}, "unknown key 'window'"),
])
def test_objective_tables_are_checked(table, words):
    with pytest.raises(AscswError, match=words):
        Objective.from_table(table, "profile p.toml: [objective]")


def test_the_erosion_alone_is_a_candidate_labelled_as_such_unless_the_objective_says_voting_only():
    keep = [0.9, 0.8, 0.95, 0.85, 0.9]
    lowers = row(15, [0.8, 0.7, 0.85, 0.75, 0.8], [0, 0, 0, 0, 0], kernel=(2, 1))  # a vote that loses cables
    alone = row(1, keep, [7, 9, 6, 7, 8], tolerance=0, kernel=(2, 1))  # the erosion alone: cuts, keeps every cable
    same = row(5, keep, [7, 9, 6, 7, 8], tolerance=10, kernel=(2, 1))  # a vote that drops nothing: the same masks
    identity = row(1, keep, [1, 1, 1, 1, 1], tolerance=0)  # kernel (1, 1) with no vote: SW off, never a candidate
    choice = choose_sw([lowers, same, alone, identity], OFF, Objective())
    assert choice["sw"] == {"kernel": [2, 1], "window": 1, "tolerance": 0} and choice["kind"] == "erosion only"
    assert choice["considered"] == 3 and choice["eligible"] == 2
    assert choice["note"].startswith("erosion only (2, 1), no vote: recall within 2 m")
    assert choice["note"].endswith("2 of the 3 SW settings (1 voting, 2 erosion only) meet the objective")
    # a vote that drops nothing alone is the erosion too, and is recorded in its one form (a one-frame window)
    assert choose_sw([lowers, same], OFF, Objective())["sw"] == {"kernel": [2, 1], "window": 1, "tolerance": 0}
    # the paper's convention: voting settings only, and here none meets the objective
    strict = choose_sw([lowers, same, alone], OFF, Objective(erosion_only=False))
    assert strict["sw"] is None and strict["kind"] == "off" and strict["considered"] == 1
    # by IoU the erosion alone is never chosen
    assert choose_sw([lowers, alone], OFF, Objective(kind="iou"))["sw"]["window"] == 15


def test_erosion_only_must_be_true_or_false(tmp_path):
    from ascsw.profiles import PROFILE_DIR, load_profile

    with pytest.raises(AscswError, match="erosion_only must be true or false"):
        Objective.from_table({"erosion_only": 1})
    assert Objective.from_table({"erosion_only": False}).erosion_only is False
    path = tmp_path / "p.toml"
    path.write_text((PROFILE_DIR / "host.toml").read_text().replace("erosion_only = true", 'erosion_only = "yes"'))
    with pytest.raises(AscswError, match="objective.erosion_only must be true or false"):
        load_profile(str(path))
