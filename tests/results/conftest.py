"""Fixtures of the results tests: a valid run record with any field changed."""

from __future__ import annotations

import pytest


@pytest.fixture
def make_record():
    """A factory of valid ``runs.json`` records (a HIL-SERL run on PickEggplant), fields overridden by keyword."""

    def make(**kw):
        r = {"method": "hil_serl", "task": "PickEggplant", "seed": 0, "steps": 1000, "sr": 0.5, "ir": 0.3,
             "ir_thirds": [0.4, 0.3, 0.2], "training_success": 0.8, "wall_clock_s": 60.0, "config": {}, "commit": "abc1234"}
        r.update(kw)
        return r

    return make
