"""Every model is bound to the cell it was trained for: one check, used by every loading point.

A cost predictor learns one cell's kinematics and obstacles: planning on it in another cell gives
wrong feasibility and durations without any error. So a checkpoint's recorded cell hash (the
`dual_arm_sim.cell.CellConfig.config_hash` of its training labels) is compared with the hash of
the cell in use, and a mismatch is refused with one line that names both hashes and the command
that makes models for the cell in use (`dual-arm-calibrate`). Experts may override it
(`allow_cell_mismatch`); the override is logged as a warning every time a model is loaded.

The RL allocator reads only cost matrices (normalized per state) and task geometry, never the
arms: it is allowed across cells, with a warning naming both hashes (its model card says why and
how to measure its transfer on a new cell). Its cell is the one its training costs came from.
"""
from __future__ import annotations

from pathlib import Path

CALIBRATE_COMMAND = "dual-arm-calibrate --cell-config {cell} --out models/<your cell>/"


class CellMismatchError(ValueError):
    """A model trained for another cell than the one in use; the message names both and the fix."""


def calibrate_command(cell_config: str | None) -> str:
    """The command that trains models for the cell YAML `cell_config`."""
    return CALIBRATE_COMMAND.format(cell=cell_config or "<your cell.yaml>")


def check_predictor_cell(model_path: str | Path, model_cell_hash: str, cell_hash: str,
                         cell_config: str | None = None, allow_mismatch: bool = False,
                         joints: tuple[int, int] | None = None) -> str | None:
    """None when the predictor at `model_path` was trained for the cell `cell_hash`.

    Otherwise raises CellMismatchError, or with `allow_mismatch` returns the warning line the caller
    must log. A checkpoint that records no cell is treated as a mismatch: nothing says it fits.
    `joints` = (the predictor's, the cell's) joints per arm: when they differ no override helps.
    """
    if model_cell_hash and model_cell_hash == cell_hash:
        return None
    trained = model_cell_hash or "an unrecorded cell"
    line = (f"cost predictor {model_path} was trained for cell {trained}, the cell in use is {cell_hash}")
    if joints is not None and joints[0] != joints[1]:
        raise CellMismatchError(f"{line} and its arms have {joints[1]} joints, the predictor's {joints[0]}: "
                                f"train one for this cell with `{calibrate_command(cell_config)}`")
    if allow_mismatch:
        return f"{line}; used anyway (allow_cell_mismatch): its costs may be wrong for this cell"
    raise CellMismatchError(f"{line}: train one for this cell with `{calibrate_command(cell_config)}` "
                            "(or set allow_cell_mismatch to use it anyway)")


def allocator_cell_hash(meta: dict) -> str:
    """The cell an allocator checkpoint's training costs came from ('' when it does not say).

    Checkpoints record it as `cell_hash`; older ones trained on the shipped predictor
    (`predictor_path` None) or on synthetic costs of the default cell get that cell's hash.
    """
    if meta.get("cell_hash"):
        return str(meta["cell_hash"])
    if meta.get("costs") == "predicted" and meta.get("predictor_path") is None:
        from dual_arm_scheduler.learning.predictor.model import load_checkpoint
        from dual_arm_scheduler.paths import shipped_model

        return load_checkpoint(shipped_model("cost_predictor.pt"))[1].cell_hash
    if meta.get("costs") == "synthetic":
        from dual_arm_sim.cell import load_cell_config

        return load_cell_config().config_hash()
    return ""


def check_allocator_cell(model_path: str | Path, meta: dict, cell_hash: str) -> str | None:
    """None when the allocator was trained for the cell `cell_hash`, else the warning line to log
    (the allocator is allowed across cells: see the module docstring)."""
    trained = allocator_cell_hash(meta)
    if trained == cell_hash:
        return None
    return (f"RL allocator {model_path} was trained on costs of cell {trained or 'unrecorded'}, the cell "
            f"in use is {cell_hash}: used anyway (it reads only cost matrices); fine-tune it with "
            "`dual-arm-calibrate ... --allocator-iterations N` if its plans lose to `matching+ls`")
