"""The sections of the two training stages: ``embedding`` and ``trajectory``, on a shared optimiser."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from zstl.config.fields import (
    Bound,
    Count,
    Dropout,
    Fraction,
    NonEmpty,
    NonNegative,
    NonNegativeInt,
    PairWeights,
    Positive,
    Upto,
    require,
)


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser, schedule and loop settings shared by both training stages.

    The defaults are the ``embedding`` section's; ``TrajectoryConfig`` declares its own
    where the ``trajectory`` section differs.

    ``precision`` is the CPU's: ``bf16`` runs the model's forward and backward under
    bfloat16 autocast, ``fp32`` in float32, and ``auto`` is ``bf16`` on a CPU with
    bfloat16 matrix units (AMX / AVX-512 BF16) and ``fp32`` elsewhere. The weights, the
    optimiser and the losses stay in float32 in every case; CUDA follows ``amp``.

    ``seed`` seeds the stage's initialisation, batch order and dropout; null: the top-level
    ``seed``, which also seeds the data. Set it to retrain on the same data with other draws.
    """

    epochs: Upto(100_000) = 2
    batch_size: Upto(4_096) = 32
    lr: Positive = 1e-3
    weight_decay: NonNegative = 1e-4
    warmup_epochs: NonNegativeInt = 1
    grad_clip: Positive | None = 1.0
    early_stopping_patience: Count | None = None
    device: Literal["auto", "cpu", "cuda"] = "auto"
    num_threads: Count | None = None
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    seed: NonNegativeInt | None = None

    def training_seed(self, data_seed: int) -> int:
        """The stage's seed: its own ``seed``, else the top-level one."""
        return data_seed if self.seed is None else self.seed


@dataclass(frozen=True)
class EmbeddingConfig(OptimConfig):
    """Embedding mode: four encoders trained with symmetric InfoNCE.

    Args:
        dim: shared embedding dimension (512).
        pairs: weight of each modality pair's InfoNCE term, keyed ``a-b``.
        learnable_temperature: learn the logit scale (init 1/tau, clamped at 100).
    """

    dim: Count = 512
    action_hidden: Count = 256
    dropout: Dropout = 0.1
    pairs: Annotated[PairWeights, NonEmpty()] = field(
        default_factory=lambda: {"text-depth": 1.0, "text-lidar": 1.0, "text-action": 1.0, "depth-lidar": 1.0}
    )
    learnable_temperature: bool = False


@dataclass(frozen=True)
class TrajectoryConfig(OptimConfig):
    """Trajectory mode: 101-token context, decoder with 50 learnable queries.

    Args:
        batch_size / weight_decay: the paper's trajectory-mode optimiser (16, 1e-5).
        lr: 5e-4; the paper's 1e-4 underfits in 40 epochs.
        dim: model width (256). layers / heads: decoder depth and heads.
        decoder: ``transformer`` or ``lstm``.
        freeze_vision: freeze ResNet-18 and cache its feature maps once.
        init_from_embedding: start the encoders from the embedding checkpoint.
        amp: mixed precision, used on CUDA only.
        collision_margin / collision_epsilon: soft collision loss shape, m.
        contrastive_pairs: InfoNCE pairs of the contrastive regulariser.
        text_pathway: ``cls`` (the paper: one token, the frozen backbone's [CLS]
            state), ``adapter`` (``text_tokens`` tokens pooled by a trainable
            adapter of ``text_layers`` layers over the backbone's token states) or
            ``sentence`` (``text_tokens`` tokens made by an MLP from the mean-pooled token
            states alone, the sentence embedding all-MiniLM-L6-v2 is trained for:
            ``models.trajectory.SentenceAdapter``).
        film: the instruction modulates the decoder queries after every layer.
        numeral_tokens: context tokens of the quantities a general numeral reader finds in
            the instruction (``models/numerals.py``: value times a learned vector, xVal); 0: none.
        sentence_token: one more context token, the instruction's mean-pooled token states
            (the sentence embedding of all-MiniLM-L6-v2's own pooling), beside the adapter's.
        text_noise: standard deviation of the Gaussian noise added to the text token states
            in training (NEFTune); 0: none.
        token_dropout: probability of dropping each text token state but the first ([CLS]) in
            training, from the adapter's attention and the sentence token (word dropout); 0: none.
        nll_beta: beta of the beta-NLL (0: the paper's plain NLL); each step's NLL is
            weighted by its detached predicted variance to the power beta, so a large
            learned variance does not stall the mean.
        supervise_padding: the steps after the expert's end are trained as standing still
            (zero commands; the NLL, pose and collision losses cover all T steps), so the
            plan itself stops. False: the paper's masked losses.
        stop_head: a per-step "still running" Bernoulli head, trained on the mask with
            weight ``w_stop``; the plan ends at its first step under 0.5.
        stop_progress: the stop head also reads the plan's own progress (distance and heading
            change of its mean commands before each step) and the instruction's quantities
            from the numeral reader (``models/stop.py``); false: a linear read-out of the
            decoder state.
        stop_length: the stop head also reads one length per plan, a read-out of the mean
            decoder state in steps, and adds ``slope * (length - t - 1/2)`` to step t's
            logit (``models/stop.LengthStopHead``); the steps are counted, not learnt.
        stop_count: each step's state reads the task's length in steps, and the logit is that
            length minus the step's index, ``slope * (L_t - t - 1/2)``
            (``models/stop.CountingStopHead``): a read-out that grows with the task's length,
            the same at every step, stops every length on its step.
        mid_task: the probability, per epoch, that a training sample with a view (see
            ``mid_task_categories``) is shown from its mid-task view instead
            (``training/mid_task.py``: observed from the expert's pose part-way along its
            path, its remaining steps the target), so that a replanning robot continues its
            task; 0: start observations only.
        mid_task_categories: which training samples get a mid-task view: ``perception`` (the
            four categories whose goal is in the scene) or ``all`` (the word-determined ones
            too: part-way through a drive or a turn, the LiDAR history shows the task's own
            motion after the approach's). ``all`` costs open-loop planning: val pose success
            43.2% against 69.2% (README, Mid-task views).
        modes: candidate plans per sample (transformer decoder only). 1: one Gaussian plan, as
            in the paper; K > 1: a mixture head (``models.trajectory.MixtureHead``), trained
            winner-takes-all with weight ``w_mode`` on the scores' cross-entropy, that
            executes its highest-scoring candidate.
        mode_spread: with ``modes`` > 1, the share of the NLL, collision and pose terms spread
            evenly over every candidate (relaxed winner-takes-all): the winner's terms weigh
            ``1 - mode_spread`` and each candidate's, the winner's included, ``mode_spread / K``,
            so a candidate the scores pick for a task it did not win still learns it; 0: the
            winner takes all.
        mode_margin: with ``modes`` > 1, the pose-error gap (``losses.sample_pose_errors``: m plus
            the heading's chord) between the runner-up candidate and the winner at which a
            sample's scores' cross-entropy takes its full weight; a smaller gap weighs
            ``gap / mode_margin``, so samples whose candidates plan alike do not train the
            score on a coin flip. 0: every sample weighs 1.
        score_fit_steps: with ``modes`` > 1, after the last epoch the scores of ``best.pt`` are
            refit on the trained planner's frozen step states over the training split's rows of
            ``score_fit_views``, this many full-batch Adam steps from zero (``training/score_fit.py``);
            every candidate plan stays the planner's own. 0: the jointly trained scores (2,000 committed).
        score_fit_views: which training rows the refit reads: ``start`` (each sample as stored,
            observed at its task's start) or ``all`` (its mid-task views too, ``mid_task``: the
            states a replanning robot plans from; committed).
        score_fit_lr: the refit's Adam learning rate.
        score_fit_margin: the refit's ``mode_margin``: its cross-entropy of each sample weighs
            ``min(1, gap / score_fit_margin)``; 0: every sample weighs 1.
    """

    epochs: Upto(100_000) = 20
    batch_size: Upto(4_096) = 16
    lr: Positive = 5e-4
    weight_decay: NonNegative = 1e-5
    warmup_epochs: NonNegativeInt = 2
    dim: Annotated[int, Bound(ge=8)] = 256
    layers: Count = 2
    heads: Count = 8
    ffn_dim: Count = 2048
    dropout: Dropout = 0.1
    decoder: Literal["transformer", "lstm"] = "transformer"
    freeze_vision: bool = True
    init_from_embedding: bool = True
    amp: bool = True
    collision_margin: NonNegative = 0.05
    collision_epsilon: Positive = 0.05
    contrastive_pairs: PairWeights = field(default_factory=lambda: {"text-action": 1.0})
    text_pathway: Literal["cls", "adapter", "sentence"] = "adapter"
    text_tokens: Count = 4
    text_layers: NonNegativeInt = 1
    film: bool = True
    numeral_tokens: Upto(8, 0) = 2
    sentence_token: bool = False
    text_noise: NonNegative = 0.3
    token_dropout: Annotated[float, Bound(ge=0.0, lt=1.0)] = 0.0
    nll_beta: Fraction = 0.5
    supervise_padding: bool = False
    stop_head: bool = True
    stop_progress: bool = False
    stop_length: bool = False
    stop_count: bool = False
    mid_task: Fraction = 0.5
    mid_task_categories: Literal["perception", "all"] = "perception"
    modes: Upto(8) = 2
    mode_spread: Fraction = 0.2
    mode_margin: NonNegative = 0.0
    score_fit_steps: Upto(100_000, 0) = 2000
    score_fit_lr: Positive = 0.01
    score_fit_margin: NonNegative = 0.5
    score_fit_views: Literal["start", "all"] = "all"

    def __post_init__(self) -> None:
        require(self.modes == 1 or self.decoder == "transformer", "trajectory.modes > 1 needs trajectory.decoder: transformer")
        require(self.stop_head or not self.stop_progress, "trajectory.stop_progress needs trajectory.stop_head: true")
        require(self.stop_head or not self.stop_length, "trajectory.stop_length needs trajectory.stop_head: true")
        require(self.stop_head or not self.stop_count, "trajectory.stop_count needs trajectory.stop_head: true")
        require(
            self.stop_progress + self.stop_length + self.stop_count <= 1,
            "trajectory.stop_progress, stop_length and stop_count are exclusive",
        )
        require(
            self.text_pathway != "cls" or self.text_tokens == 1,
            f"trajectory.text_tokens must be 1 with text_pathway 'cls', got {self.text_tokens}",
        )
        require(
            self.text_pathway != "sentence" or not self.sentence_token,
            "trajectory.sentence_token repeats text_pathway 'sentence': set it false",
        )
        require(self.dim % self.heads == 0, f"trajectory.dim ({self.dim}) must be divisible by trajectory.heads ({self.heads})")
