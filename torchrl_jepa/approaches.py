"""The paper's ten training approaches (Table 1) as data.

Each approach says which losses shape the state encoder, whether the JEPA prediction loss L_pred
also trains the encoder (joint) or only a predictor on a frozen encoder afterwards (Sep), and which
distance the planner uses as its cost.

* **Sep** (two phases): phase 1 trains the encoder alone with its losses; phase 2 freezes it (eval
  mode) and trains the predictor with L_pred.
* **Joint** (one phase): the sum of L_pred and the encoder losses trains all networks.

Beyond Table 1, ``two_level`` (appendix "Separate predictive and planning representations")
learns a prediction space as pred_VCReg (its phases and budget) and a second, planning space with
L_VF on a second encoder; a learned map ``h`` takes prediction latents to the planning space,
where MPPI pays ``d(h(z_t), h(z_g))`` (see :class:`~torchrl_jepa.models.MappedDistance`)."""

from __future__ import annotations

from dataclasses import dataclass

from torchrl_jepa.objectives.registry import ENCODER_LOSSES

DISTANCES = ("euclidean", "iqe", "squared")
PREDICTION_TARGETS = ("online", "detach", "ema")


@dataclass(frozen=True)
class Approach:
    """One row of Table 1.

    Attributes:
        name: the paper's name.
        encoder_losses: names of registered encoder losses
            (:data:`~torchrl_jepa.objectives.registry.ENCODER_LOSSES`; "value" is L_VF).
        sep: True for the two-phase Sep training, False for joint training.
        value_distance: the distance of L_VF (``"euclidean"`` or ``"iqe"``), None without L_VF.
        prediction_target: where L_pred takes its targets in joint training: ``"online"`` (with
            gradient, as PLDM), ``"ema"`` (an EMA target encoder, pred_EMA) or ``"detach"``.
        planning_distance: the MPPI cost between predicted and goal latents.
        planning_level: for two-level approaches, the (Sep, L_VF) approach whose encoder losses
            train a second encoder that defines the planning space; None otherwise.
    """

    name: str
    encoder_losses: tuple[str, ...]
    sep: bool
    value_distance: str | None = None
    prediction_target: str = "online"
    planning_distance: str = "euclidean"
    planning_level: str | None = None

    def __post_init__(self):
        unknown = set(self.encoder_losses) - set(ENCODER_LOSSES)
        if unknown:
            raise ValueError(
                f"unknown encoder losses {sorted(unknown)}; registered: {list(ENCODER_LOSSES)}"
            )
        if self.planning_level is not None:
            level = APPROACHES.get(self.planning_level)
            if level is None or not (level.sep and level.uses_value):
                raise ValueError(
                    f"planning_level must be a Table-1 Sep approach with L_VF, got {self.planning_level!r}"
                )
        elif ("value" in self.encoder_losses) != (self.value_distance is not None):
            raise ValueError("value_distance must be set exactly when the value loss is used")
        if self.prediction_target not in PREDICTION_TARGETS:
            raise ValueError(
                f"prediction_target must be one of {PREDICTION_TARGETS}, got {self.prediction_target!r}"
            )
        if self.planning_distance not in DISTANCES:
            raise ValueError(
                f"planning_distance must be one of {DISTANCES}, got {self.planning_distance!r}"
            )

    @property
    def uses_value(self) -> bool:
        """Whether L_VF is trained (on the encoder, or on the planning encoder of two levels)."""
        return "value" in self.encoder_losses or self.planning_level is not None

    @property
    def two_level(self) -> bool:
        return self.planning_level is not None


def _vf(name: str, distance: str, extra: tuple[str, ...] = (), sep: bool = True) -> Approach:
    return Approach(
        name, ("value", *extra), sep, value_distance=distance, planning_distance=distance
    )


APPROACHES: dict[str, Approach] = {
    a.name: a
    for a in (
        Approach("Contrastive", ("contrastive",), sep=True),
        Approach("Regressive", ("regressive", "vcreg"), sep=True),
        Approach("pred_VCReg", ("vcreg",), sep=False, planning_distance="squared"),
        Approach("pred_EMA", (), sep=False, prediction_target="ema", planning_distance="squared"),
        _vf("VF", "euclidean"),
        _vf("VF_pred", "euclidean", sep=False),
        _vf("VF_quasi", "iqe"),
        _vf("VF_quasi_pred", "iqe", sep=False),
        _vf("VF_VCReg", "euclidean", ("vcreg",)),
        _vf("VF_VCReg_pred", "euclidean", ("vcreg",), sep=False),
    )
}


#: Approaches beyond Table 1 (appendix experiments).
EXTRA_APPROACHES: dict[str, Approach] = {
    a.name: a
    for a in (
        Approach(
            "two_level",
            ("vcreg",),
            sep=False,
            value_distance="euclidean",
            planning_distance="euclidean",
            planning_level="VF",
        ),
    )
}
ALL_APPROACHES: dict[str, Approach] = {**APPROACHES, **EXTRA_APPROACHES}


def get_approach(name: str | Approach) -> Approach:
    """The :class:`Approach` called ``name``; unknown names list the valid ones."""
    if isinstance(name, Approach):
        return name
    if name not in ALL_APPROACHES:
        raise ValueError(
            f"unknown approach {name!r}; valid approaches: {', '.join(ALL_APPROACHES)}"
        )
    return ALL_APPROACHES[name]
