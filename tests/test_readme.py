"""The README's quickstart runs (at a smaller scale)."""

from __future__ import annotations

import os
import re

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def _blocks():
    with open(os.path.join(ROOT, "README.md")) as f:
        return re.findall(r"```python\n(.*?)```", f.read(), flags=re.S)


def test_quickstart_torchrl_loop_runs():
    code = _blocks()[0]
    assert "Collector" in code and "total_frames=5_000" in code
    code = code.replace("total_frames=5_000", "total_frames=100").replace(
        "range(batch.numel())", "range(2)")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert 0.0 <= float(namespace["human"]) <= 1.0
    assert len(namespace["buffer"].online) == 100


def test_quickstart_gymnasium_runs():
    code = _blocks()[1]
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["info"]["intervener"] in (0, 2)


def test_quickstart_critic_runs():
    code = _blocks()[2]
    assert "make_intervention_module" in code
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    td = namespace["td"]
    assert td["intervention_score"].shape == (30, 1) and namespace["trigger"].dtype == __import__("torch").bool
    assert {"q_future", "risk", "future_latent"} <= set(td.keys())


def test_quickstart_recovery_runs():
    code = _blocks()[3]
    assert "RecoveryMemory.from_segments" in code and "RecoveryActor" in code
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    torch = __import__("torch")
    now, memory, chunk = namespace["now"], namespace["memory"], namespace["chunk"]
    assert tuple(chunk.shape) == (8, 7)
    index = int(now["recovery_goal", "index"].reshape(-1)[0])
    assert 0 <= index < len(memory)
    assert now["recovery_chunk_valid"].dtype == torch.bool
    assert bool(now["recovery_chunk_valid"].all())            # FAST decodes under the coefficient budget
    assert tuple(namespace["flow_chunk"].shape) == (8, 7)      # the flow head: same keys, no tokenizer


def test_drive_it_yourself_runs():
    code = _blocks()[4]
    assert "make_teleop_env" in code and "ScriptedDevice" in code
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["who"] == [0, 2, 2, 0]
