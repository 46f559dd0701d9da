"""Run stage: the result of a run (SI arrays and metadata), its .npz file, and the parts
of its metadata every run front-end writes (the model's constants, the amplifier, the
fault text)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from afmgen.errors import InputError
from afmgen.files import check_out_file, write_atomic
from afmgen.physics.observers import STATE_NAMES
from afmgen.modelfile.facts import SimStatus
from afmgen.modelfile.types import ModelFile

# Units of the dimensional entries of Result.meta (also written into it as meta["units"]).
META_UNITS = {
    "dt": "s", "t_end": "s", "largest_stable_step": "s", "u_max": "V", "z_b": "m", "K_t": "N/m", "m_t": "kg",
    "A_H": "J", "R_H": "J m^6", "r_t": "m", "epsilon": "1", "reference_parameters.amplitude_x": "m",
    "reference_parameters.line_period": "s", "reference_parameters.line_step_y": "m",
}
STATUS_TEXT = {int(s): s.text for s in SimStatus if s is not SimStatus.OK}  # the C loop's faults, in words
REFERENCE_KEYS = ("amplitude_x", "line_period", "line_step_y")


@dataclass
class Result:
    """Recorded rows of one run (SI) and its metadata."""

    t: np.ndarray  # (N,) s
    x: np.ndarray  # (N, n_w): x_t, v_t, x_p, v_p, then the observer's states (component-major)
    u: np.ndarray  # (N, 3) V
    f_ts: np.ndarray  # (N,) N
    ref: np.ndarray  # (N, 6): x_1* (m), x_2* (m/s)
    meta: dict = field(default_factory=dict)
    wall_s: float = 0.0  # s: the whole run, build included
    steps: int = 0
    extra: dict = field(default_factory=dict)  # more (N, ...) arrays of the .npz, e.g. a sampled run's y
    build_s: float = 0.0  # s: the part of wall_s before the first step (compile or load the loop, set it up)

    @property
    def run_s(self) -> float:
        """Wall time of the steps alone [s]: ``wall_s`` without ``build_s``."""
        return max(self.wall_s - self.build_s, 0.0)

    @property
    def x_t(self):
        return self.x[:, 0:3]

    @property
    def v_t(self):
        return self.x[:, 3:6]

    @property
    def x_p(self):
        return self.x[:, 6:9]

    @property
    def v_p(self):
        return self.x[:, 9:12]

    @property
    def e1(self):
        """Tip position error e_1 = x_t - x_1* (N, 3) [m]."""
        return self.x_t - self.ref[:, 0:3]

    @property
    def e_1(self):
        """Tip position error e_1 = x_t - x_1* (N, 3) [m] (the same as ``e1``)."""
        return self.e1

    @property
    def x_ref(self):
        """Reference position x_1* (N, 3) [m]."""
        return self.ref[:, 0:3]

    @property
    def v_ref(self):
        """Reference velocity x_2* (N, 3) [m/s]."""
        return self.ref[:, 3:6]

    @property
    def u_amp(self):
        """Voltage the amplifier applies to the piezotube (N, 3) [V]: its output state when
        it has a bandwidth, else the command ``u`` clipped to its range (meta ``amplifier``)."""
        amp = self.meta.get("amplifier") or {"u_max": [np.inf] * 3, "bandwidth": None}
        if amp["bandwidth"]:
            k = amp["state_index"]
            return self.x[:, k : k + 3]
        lim = np.asarray(amp["u_max"], dtype=float)
        u = self.extra.get("u_held", self.u)  # a sampled run holds a (delayed) command
        return np.where(u > lim, lim, np.where(u < -lim, -lim, u))

    def observer_state(self, name: str) -> np.ndarray:
        """(N, 3) observer component ``name`` (see afmgen.physics.observers.STATE_NAMES)."""
        names = STATE_NAMES[self.meta["observer"]]
        j = names.index(name)
        return self.x[:, 12 + 3 * j : 12 + 3 * j + 3]

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the .npz (README, "Output format"), SI: t, the plant state, u,
        f_ts, the reference x_ref, v_ref, the tip error e_1, and the observer's estimates."""
        out = {"t": self.t, "x_t": self.x_t, "v_t": self.v_t, "x_p": self.x_p, "v_p": self.v_p, "u": self.u,
               "u_amp": self.u_amp, "f_ts": self.f_ts, "x_ref": self.x_ref, "v_ref": self.v_ref, "e_1": self.e_1}
        kind = self.meta.get("observer") if "sampled" not in self.meta else None  # the firmware keeps its estimate
        out.update(self.extra)
        if kind:
            for key, name in (("xhat_t", "xhat_1t"), ("vhat_t", "xhat_2t"), ("xhat_p", "xhat_1p"), ("vhat_p", "xhat_2p")):
                out[key] = self.observer_state(name)
            sigma = self.observer_state("sigma" if kind == "combined" else "sigma_2")
            out["f_hat"] = self.meta["m_t"] * sigma[:, 2]  # N: M_t sigma^ on the z axis
            if kind == "cascaded":
                out["sigma_1"] = self.observer_state("sigma_1")
        return out


def amplifier_flags(model: ModelFile, saturated: np.ndarray, slewed: np.ndarray, points: int) -> list[str]:
    """The summary's warnings for a run whose command exceeded the amplifier's range (or
    hit its slew limit) on more than ``[amplifier] max_saturated_fraction`` of its points:
    one line per kind, naming the axes and their fractions."""
    limit = model.amplifier.max_saturated_fraction
    flags = []
    for what, counts in (("beyond the amplifier's range", saturated), ("at the amplifier's slew-rate limit", slewed)):
        frac = np.asarray(counts) / max(points, 1)
        over = np.flatnonzero(frac > limit)
        if len(over):
            axes = ", ".join(f"{'xyz'[i]} {frac[i]:.3g}" for i in over)
            flags.append(f"the command was {what} on a fraction {axes} of the steps (amplifier.max_saturated_fraction "
                         f"= {limit:g}): the instrument cannot follow this run")
    return flags


def check_out_path(path: str | Path) -> Path:
    """Validate an output .npz path before any work is done (InputError otherwise)."""
    return check_out_file(path, (".npz",))


def write_npz(result: Result, path: str | Path) -> None:
    """Write the result as .npz (SI arrays + ``meta`` JSON string), atomically."""
    path = check_out_path(path)
    arrays, meta = result.arrays(), np.array(json.dumps(result.meta, sort_keys=True))
    try:
        write_atomic(path, lambda fh: np.savez(fh, **arrays, meta=meta))
    except OSError as exc:
        raise InputError(f"--out: cannot write in {str(path.parent)!r} ({exc.strerror})") from None


def model_meta(model: ModelFile, scenario: str, code_sha256: str, desc) -> dict:
    """The entries of a run's meta that name the design and its constants: the scenario,
    its controller and observer, the model file and its hash, the code's hash, z_b [m],
    K_t [N/m] per axis and the plant's constants (SI, META_UNITS)."""
    sc, plant = model.scenario(scenario), model.plant
    return {"scenario": scenario, "controller": sc.controller, "model_file": model.name, "model_sha256": model.sha256,
            "code_sha256": code_sha256, "observer": sc.observer, "z_b": desc.z_b,
            "K_t": [float(ax.k_t) for ax in desc.axes], "m_t": plant.m_t, "A_H": plant.A_H, "R_H": plant.R_H,
            "r_t": plant.r_t, "epsilon": plant.epsilon}


def amplifier_meta(model: ModelFile, state_index: int | None, amp_sat, slewed, points: int) -> dict:
    """The amplifier's entries of a run's meta: ``amplifier`` (its range u_max (3,) V,
    bandwidth (3,) Hz or None, slew_rate (3,) V/s or None, the flag threshold and where
    its output sits in the recorded state, ``state_index``, None without a bandwidth),
    the points whose command exceeded the range or whose output was slew-limited per
    axis and their fractions of ``points``, and the warnings (:func:`amplifier_flags`)."""
    amp = model.amplifier
    return {
        "amplifier": {"u_max": [float(v) for v in amp.u_max],
                      "bandwidth": list(amp.bandwidth) if amp.bandwidth else None,
                      "slew_rate": list(amp.slew_rate) if amp.slew_rate else None,
                      "max_saturated_fraction": amp.max_saturated_fraction,
                      "state_index": state_index},
        "amplifier_saturated_steps": amp_sat.tolist(),
        "amplifier_saturated_fraction": (amp_sat / points).tolist(),
        "slew_limited_steps": slewed.tolist(),
        "slew_limited_fraction": (slewed / points).tolist(),
        "flags": amplifier_flags(model, amp_sat, slewed, points),
    }


def fault_text(what: str, status: int, t: float, where: str, state: np.ndarray, z_b: float) -> str:
    """The one-line message of a run that faulted: ``what`` ("simulation", ...), the
    fault in words, when (t [s], ``where``: e.g. "step 12") and the offending state's
    tip and piezo positions [m] and gap."""
    return (f"{what}: {STATUS_TEXT.get(status, 'fault')} at t = {t:.6g} s ({where}); "
            f"x_t = [{', '.join(f'{v:.4g}' for v in state[0:3])}] m, gap z_b + x_tz = {z_b + state[2]:.4g} m, "
            f"x_p = [{', '.join(f'{v:.4g}' for v in state[6:9])}] m")
