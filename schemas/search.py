"""Search contracts: method names, their parts, and the QD hyper-parameters.

A *method* of the paper (§IV "Compared methods") is an optimiser run in a search space:
``contact_cma_mae`` is CMA-MAE searching the contact-based space, ``rand_sample`` is
random sampling of the naive space. :func:`method_parts` is the one table that splits a
method into its two parts, and :class:`SearchParams` holds every hyper-parameter of the
optimisers, with its source (paper appendix A, pyribs, or our choice) in its
description.
"""

from __future__ import annotations

from enum import StrEnum
from types import MappingProxyType
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

from placeit.schemas.numbers import JsonFloat, JsonInt

__all__ = [
    "DEFAULT_OMITTED",
    "METHOD_PARTS",
    "MethodName",
    "OptimizerName",
    "SearchParams",
    "SearchSpaceName",
    "method_of",
    "method_parts",
]


class MethodName(StrEnum):
    """The ten methods compared in the paper (§IV "Compared methods")."""

    RAND_SAMPLE = "rand_sample"
    FACE_ALIGNMENT = "face_alignment"
    PCA_ALIGNMENT = "pca_alignment"
    CONTACT_RAND_SAMPLE = "contact_rand_sample"
    ME_RAND = "me_rand"
    ME_SCS = "me_scs"
    CMA_MAE = "cma_mae"
    CONTACT_ME_RAND = "contact_me_rand"
    CONTACT_ME_SCS = "contact_me_scs"
    CONTACT_CMA_MAE = "contact_cma_mae"


class SearchSpaceName(StrEnum):
    """How a genome θ ∈ [-1, 1]^d becomes the initial pose of the object.

    ``naive`` controls position and orientation directly; ``contact`` places the object
    in a cone around the normal of a support triangle; ``face_alignment`` and
    ``pca_alignment`` are the prior-based baselines of the paper.
    """

    NAIVE = "naive"
    CONTACT = "contact"
    FACE_ALIGNMENT = "face_alignment"
    PCA_ALIGNMENT = "pca_alignment"


class OptimizerName(StrEnum):
    """The optimiser that proposes genomes (``placeit.engine.qd.optimizers``)."""

    RANDOM = "random"
    ME_RAND = "me_rand"
    ME_SCS = "me_scs"
    CMA_MAE = "cma_mae"


METHOD_PARTS: MappingProxyType[MethodName, tuple[OptimizerName, SearchSpaceName]] = (
    MappingProxyType(
        {
            MethodName.RAND_SAMPLE: (OptimizerName.RANDOM, SearchSpaceName.NAIVE),
            MethodName.FACE_ALIGNMENT: (OptimizerName.RANDOM, SearchSpaceName.FACE_ALIGNMENT),
            MethodName.PCA_ALIGNMENT: (OptimizerName.RANDOM, SearchSpaceName.PCA_ALIGNMENT),
            MethodName.CONTACT_RAND_SAMPLE: (OptimizerName.RANDOM, SearchSpaceName.CONTACT),
            MethodName.ME_RAND: (OptimizerName.ME_RAND, SearchSpaceName.NAIVE),
            MethodName.ME_SCS: (OptimizerName.ME_SCS, SearchSpaceName.NAIVE),
            MethodName.CMA_MAE: (OptimizerName.CMA_MAE, SearchSpaceName.NAIVE),
            MethodName.CONTACT_ME_RAND: (OptimizerName.ME_RAND, SearchSpaceName.CONTACT),
            MethodName.CONTACT_ME_SCS: (OptimizerName.ME_SCS, SearchSpaceName.CONTACT),
            MethodName.CONTACT_CMA_MAE: (OptimizerName.CMA_MAE, SearchSpaceName.CONTACT),
        }
    )
)
"""Method → (optimiser, search space), for all ten methods of the paper."""

_PARTS_TO_METHOD = MappingProxyType({parts: method for method, parts in METHOD_PARTS.items()})


def method_parts(method: MethodName | str) -> tuple[OptimizerName, SearchSpaceName]:
    """Splits a method into the optimiser and the search space it runs.

    Args:
        method: A :class:`MethodName` or its string value, e.g. ``"contact_me_rand"``.

    Returns:
        ``(optimizer, search_space)``, e.g. ``(OptimizerName.ME_RAND,
        SearchSpaceName.CONTACT)``.

    Raises:
        ValueError: ``method`` is not one of the ten method names.
    """
    try:
        key = MethodName(method)
    except ValueError:
        valid = ", ".join(m.value for m in MethodName)
        raise ValueError(f"unknown method {method!r}; use one of: {valid}") from None
    return METHOD_PARTS[key]


def method_of(optimizer: OptimizerName | str, search_space: SearchSpaceName | str) -> MethodName:
    """Inverse of :func:`method_parts`.

    Args:
        optimizer: An :class:`OptimizerName` or its value.
        search_space: A :class:`SearchSpaceName` or its value.

    Returns:
        The method that runs ``optimizer`` in ``search_space``.

    Raises:
        ValueError: The combination is not one of the paper's methods (for example a QD
            optimiser in the ``face_alignment`` space).
    """
    parts = (OptimizerName(optimizer), SearchSpaceName(search_space))
    try:
        return _PARTS_TO_METHOD[parts]
    except KeyError:
        raise ValueError(
            f"no method runs optimizer {parts[0].value!r} in search space "
            f"{parts[1].value!r}; the prior-based spaces face_alignment and pca_alignment "
            "are only sampled at random (see METHOD_PARTS for the valid pairs)"
        ) from None


class SearchParams(BaseModel):
    """Hyper-parameters of every optimiser, in one place.

    Defaults follow the paper's appendix A ("Algorithms") unless a field's description
    says otherwise. The archive resolution is not here: it belongs to the scenario's
    measure space and is passed to the optimisers separately.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    batch_size: JsonInt = Field(
        500,
        ge=1,
        le=100_000,
        description=(
            "Genomes per batch for random sampling (rand_sample, face_alignment, "
            "pca_alignment, contact_rand_sample). Default: paper appendix A, μ = λ = 500 "
            "(using the MAP-Elites batch for random sampling is our choice; it only "
            "sets how often results are streamed, not the sampling distribution)."
        ),
    )
    mu: JsonInt = Field(
        500,
        ge=1,
        le=100_000,
        description=(
            "MAP-Elites: number of uniformly random genomes per initial batch, repeated "
            "until the archive holds at least one elite. Default: paper appendix A (μ)."
        ),
    )
    lambda_: JsonInt = Field(
        500,
        ge=1,
        le=100_000,
        description="MAP-Elites: offspring per batch. Default: paper appendix A (λ).",
    )
    mutation_prob: JsonFloat = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description=(
            "MAP-Elites: probability that each gene of an offspring is mutated "
            "(independently per gene). Default: paper appendix A (ind_pb = 0.3). "
            "0 copies parents unchanged (useful for tests)."
        ),
    )
    mutation_sigma: JsonFloat = Field(
        0.1,
        ge=0.0,
        le=2.0,
        description=(
            "MAP-Elites: standard deviation of the Gaussian N(0, σ) added to a mutated "
            "gene, in genome units (genomes live in [-1, 1]; the result is clipped "
            "there). Default: paper appendix A (σ = 0.1)."
        ),
    )
    n_emitters: JsonInt = Field(
        15,
        ge=1,
        le=1_000,
        description=(
            "CMA-MAE: number of EvolutionStrategyEmitters. Default: paper appendix A "
            "(15, as in Fontaine et al. 2023)."
        ),
    )
    emitter_batch: JsonInt = Field(
        36,
        ge=2,
        le=10_000,
        description=(
            "CMA-MAE: genomes per emitter per batch (a batch holds n_emitters × "
            "emitter_batch genomes). Default: paper appendix A (36, as in Fontaine "
            "et al. 2023). At least 2 so that CMA-ES has a parent to select."
        ),
    )
    sigma0: JsonFloat = Field(
        0.2,
        gt=0.0,
        le=2.0,
        description=(
            "CMA-MAE: initial CMA-ES step size, in genome units. Default 0.2 is our "
            "choice (the paper does not give it; pyribs tutorials use 0.5 on [-1, 1]). "
            "Very large values make CMA-ES resample many times to stay in the bounds."
        ),
    )
    alpha: JsonFloat = Field(
        0.2,
        gt=0.0,
        le=1.0,
        description=(
            "CMA-MAE: archive learning rate α (GridArchive learning_rate). Default: "
            "paper appendix A (0.2); the pyribs CMA-MAE tutorial and the authors' earlier "
            "code use 0.01. Benchmarked (RESULTS.md §3b): at 20 000 evaluations the two "
            "give the same coverage within the seed-to-seed spread (0.2 ahead or equal "
            "on six of nine scenarios, mean ratio 0.99), so the paper's value stays."
        ),
    )
    f_min: JsonFloat = Field(
        -10_000.0,
        lt=0.0,
        ge=-1e12,
        allow_inf_nan=False,
        description=(
            "Lowest fitness: CMA-MAE threshold_min, the QD-score offset, the objective "
            "told for failed evaluations, and the boundary below which ME_scs keeps "
            "failures. Every successful fitness (−σ) must be above it. Default: paper "
            "appendix A (f_min = −10000)."
        ),
    )
    ranker: Literal["imp", "2imp", "obj", "2obj", "rd", "2rd"] = Field(
        "imp",
        description=(
            "CMA-MAE: pyribs ranker of each emitter. Default 'imp' (improvement over the "
            "cell threshold), as in CMA-MAE (Fontaine et al. 2023) and the pyribs "
            "tutorial (docs/design.md §5)."
        ),
    )
    selection_rule: Literal["mu", "filter"] = Field(
        "mu",
        description=(
            "CMA-MAE: pyribs selection rule; 'mu' takes the best half of each emitter's "
            "batch as CMA-ES parents. Default: pyribs CMA-MAE tutorial."
        ),
    )
    restart_rule: Literal["basic", "no_improvement"] | Annotated[StrictInt, Field(ge=1)] = Field(
        "basic",
        description=(
            "CMA-MAE: when an emitter restarts. 'basic' restarts only on the CMA-ES "
            "convergence tests, as in the pyribs CMA-MAE tutorial (note that "
            "EvolutionStrategyEmitter's own default is 'no_improvement'); an integer "
            "restarts every that many iterations."
        ),
    )
    cma_x0: Literal["uniform", "zeros"] = Field(
        "uniform",
        description=(
            "CMA-MAE: initial mean of each emitter: 'uniform' draws one point per "
            "emitter uniformly in [-1, 1]^d, 'zeros' starts all of them at the centre "
            "(as in the pyribs tutorial). Default 'uniform' is our choice: with rare "
            "successes, 15 starting points explore more than one. (Whatever this is, "
            "an emitter that restarts while the archive is still empty restarts at a "
            "uniform point.)"
        ),
    )

    contact_orientation: Literal["free", "cone"] = Field(
        "free",
        description=(
            "Contact space (contact_* methods): the object's orientation. 'free': a "
            "rotation vector from three genes, unconstrained (our default). 'cone': the "
            "paper's 'positioned and oriented within a cone around the triangle's "
            "normal' — contact_axis points within the cone (30°) around the support "
            "triangle's normal, with a free roll about it (ContactSpace). Read by the "
            "search space, not the optimiser."
        ),
    )
    contact_axis: tuple[JsonFloat, JsonFloat, JsonFloat] = Field(
        (0.0, 0.0, 1.0),
        description=(
            "Contact space, contact_orientation 'cone': the object-frame axis kept within "
            "the cone around the normal. Default +z: the up of a mesh authored standing "
            "on z = 0 (every built-in object), so the object meets the triangle the way "
            "it stands."
        ),
    )

    face_support: Literal["upward", "any"] = Field(
        "upward",
        exclude_if=lambda v: v == "upward",
        description=(
            "Face alignment (face_alignment method): which support triangles are "
            "sampled. 'upward' (default, our choice): only those one can put something "
            "on (normal · up > 1e-6; every triangle when there is none). 'any': every "
            "positive-area triangle of the support, area-weighted, whatever its normal "
            "— the paper's 'randomly sampling … a triangle mesh from both the object "
            "… and the support object' (§IV). Read by the search space, not the "
            "optimiser; left out of the job identity at its default "
            "(docs/design.md §5)."
        ),
    )
    pca_offset: Literal["capped", "paper"] = Field(
        "capped",
        exclude_if=lambda v: v == "capped",
        description=(
            "PCA alignment (pca_alignment method): how far the object's COM may start "
            "from the support's centroid axis, per horizontal axis. 'capped' (default, "
            "our choice): a tenth of the support's smaller horizontal half-extent "
            "(about ±3 cm on the table, 5 mm on the hole block), so the drop stays over "
            "the support's centre. 'paper': the whole half-extent, the COM anywhere "
            "over the support's footprint box — the paper (§IV) states no bound on the "
            "offset. Read by the search space, not the optimiser; left out of the job "
            "identity at its default (docs/design.md §5)."
        ),
    )

    @field_validator("contact_axis")
    @classmethod
    def _nonzero_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        norm = sum(x * x for x in v) ** 0.5
        if not norm > 1e-9 or norm == float("inf"):
            raise ValueError(f"contact_axis must be a finite non-zero vector; got {v}")
        return v


#: :class:`SearchParams` fields added after job identities were first stored: a dump
#: leaves each out while it holds its default (``exclude_if``), so the job identity and
#: checkpoints of a job that does not use the switch are the ones it had before it.
DEFAULT_OMITTED: tuple[str, ...] = ("face_support", "pca_offset")

#: The :class:`SearchParams` fields each optimiser reads; the others do not change its
#: genomes. Two runs of one optimiser with equal values for these fields (and equal
#: seeds, scenario and budget) propose the same genomes.
OPTIMIZER_PARAMS: MappingProxyType[OptimizerName, tuple[str, ...]] = MappingProxyType(
    {
        OptimizerName.RANDOM: ("batch_size", "f_min"),
        OptimizerName.ME_RAND: ("mu", "lambda_", "mutation_prob", "mutation_sigma", "f_min"),
        OptimizerName.ME_SCS: ("mu", "lambda_", "mutation_prob", "mutation_sigma", "f_min"),
        OptimizerName.CMA_MAE: (
            "n_emitters",
            "emitter_batch",
            "sigma0",
            "alpha",
            "f_min",
            "ranker",
            "selection_rule",
            "restart_rule",
            "cma_x0",
        ),
    }
)


def params_for(optimizer: OptimizerName | str, params: SearchParams) -> dict[str, object]:
    """The hyper-parameters ``optimizer`` reads, as JSON-ready values.

    Args:
        optimizer: An :class:`OptimizerName` or its value.
        params: The full hyper-parameter set.

    Returns:
        ``{field: value}`` for the fields in :data:`OPTIMIZER_PARAMS` of ``optimizer``,
        in that order.
    """
    dumped = params.model_dump(mode="json")
    return {name: dumped[name] for name in OPTIMIZER_PARAMS[OptimizerName(optimizer)]}
