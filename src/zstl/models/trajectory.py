"""Trajectory mode: a 100 + K token context decoded into 50 Gaussian velocity commands.

The context is 49 depth tokens (ResNet-18 map + row/column position embeddings),
51 LiDAR tokens (one per scan + temporal position embeddings) and K instruction
tokens, each plus a learned modality embedding, all at width ``dim``. The paper's
instruction token is one, the frozen backbone's [CLS] state (``text_pathway: cls``,
the 101-token context); ``text_pathway: adapter`` makes it ``text_tokens`` tokens,
attention-pooled by a trainable ``TextAdapter`` from the backbone's token states, and
``text_pathway: sentence`` makes them with a ``SentenceAdapter`` from the mean of those states
alone (the sentence embedding; measured and not kept, see the README). Two more
kinds of instruction token can follow: the mean-pooled token states (``sentence_token``, the
sentence embedding as HULC conditions on it) and one token per quantity the numeral reader
finds in the text (``numeral_tokens``, ``models/numerals.py``). In training, Gaussian noise of
``text_noise`` can be added to the token states (NEFTune).

The decoder follows DETR (``models/transformer.py`` of facebookresearch/detr):
``num_steps`` learnable queries, the query embedding re-added at every layer,
post-norm layers, and the last layer's output read out. Where DETR decodes from
zeros, every query here starts from the projected instruction token (which is also
in the context): decoded from zeros, the one text token among 101 reached the
queries only through cross-attention, and on the CPU budget the decoder learned to
ignore it, predicting the same plan for every instruction. With ``film``, the
instruction (the mean of its tokens) also modulates the queries after every layer
(``FiLM``). The alternative is an autoregressive LSTM. Both end in ``GaussianHead``: linear mean
and log-variance, the log-variance clamped to [-10, 2]. With ``stop_head``, a ``running``
logit per step says whether the task is still running there (trained on the dataset's
mask; ``models/stop.py``: a linear read-out, with ``stop_progress`` one that also reads
the plan's own progress and the instruction's quantities, with ``stop_length`` one that
adds a per-plan length in steps minus the step's index, or with ``stop_count`` each step's
own read-out of the length minus its index); the plan ends at its first step
under 0.5 (``zstl.sim.execution``). With ``modes`` K > 1 the Gaussian head is a
``MixtureHead``: K candidate plans and a score for each, the highest-scoring one executed
(MultiPath), trained winner-takes-all (``training.objectives``).

The mean is not squashed with tanh: expert commands sit exactly at the bounds +-1
(full speed), which a tanh only reaches at infinite pre-activation, and the NLL stays
the plain Gaussian one. Code that executes ``mu`` should clamp it to [-1, 1].

For the contrastive regulariser the model also returns unit embeddings of the
modalities in ``trajectory.contrastive_pairs``: the mean of each modality's projected
tokens, and the projected ``ActionEncoder`` output for the ground-truth actions.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zstl.schema import keys
from zstl.config import Params, TrajectoryConfig, WorldConfig
from zstl.sim.execution import Plan, full_length, stop_from_running
from zstl.schema.modalities import MODALITIES, pair_modalities
from zstl.models.attention import attend
from zstl.models.dropout import Dropout
from zstl.models.encoders import RESNET_STRIDE, ActionEncoder, DepthEncoder, LidarEncoder, Projection
from zstl.models.encoders import build_depth_encoder, build_lidar_encoder
from zstl.models.numerals import MAX_NUMERALS, NumeralTokens, numeral_features
from zstl.models.stop import ProgressStopHead, build_stop_head
from zstl.models.text import TextEncoder, build_text_encoder, pool

LOG_VAR_MIN, LOG_VAR_MAX = -10.0, 2.0


class GaussianHead(nn.Module):
    """(..., d) -> mean (..., 3) and clamped log-variance (..., 3)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.mu = nn.Linear(dim, 3)
        self.log_var = nn.Linear(dim, 3)

    def forward(self, h: Tensor) -> tuple[Tensor, Tensor]:
        return self.mu(h), self.log_var(h).clamp(LOG_VAR_MIN, LOG_VAR_MAX)


class Mixture(NamedTuple):
    """K candidate plans of B samples and their scores (``trajectory.modes``)."""

    mu: Tensor  # (B, K, T, 3)
    log_var: Tensor  # (B, K, T, 3)
    logits: Tensor  # (B, K): which candidate the planner executes (the highest)


class MixtureHead(nn.Module):
    """Step states (B, T, d) -> K Gaussian plans and a score per plan (MultiPath-style).

    Each step's state is read out by K linear Gaussian heads; the scores are a linear
    read-out of the mean step state. Trained winner-takes-all (``training.objectives``):
    the candidate whose executed poses lie nearest the expert's takes the trajectory
    losses and is the scores' cross-entropy target, so where demonstrations differ (the
    side ``go_around`` passes on) each candidate can keep one of them instead of their
    average.
    """

    def __init__(self, dim: int, modes: int) -> None:
        super().__init__()
        self.modes = modes
        self.mu = nn.Linear(dim, 3 * modes)
        self.log_var = nn.Linear(dim, 3 * modes)
        self.score = nn.Linear(dim, modes)

    def forward(self, h: Tensor) -> Mixture:
        b, t, _ = h.shape
        mu = self.mu(h).view(b, t, self.modes, 3).transpose(1, 2)  # (B, K, T, 3)
        log_var = self.log_var(h).view(b, t, self.modes, 3).transpose(1, 2).clamp(LOG_VAR_MIN, LOG_VAR_MAX)
        return Mixture(mu, log_var, self.score(h.mean(dim=1)))  # logits (B, K)


def select_mode(mixture: Mixture, mode: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The candidate ``mode`` (B,) of each sample, the highest-scoring one by default: mu, log_var (B, T, 3)."""
    mode = mixture.logits.argmax(dim=1) if mode is None else mode
    rows = torch.arange(len(mode), device=mode.device)
    return mixture.mu[rows, mode], mixture.log_var[rows, mode]


def build_head(dim: int, modes: int) -> nn.Module:
    """``GaussianHead`` for one plan, ``MixtureHead`` for ``modes`` > 1."""
    return GaussianHead(dim) if modes == 1 else MixtureHead(dim, modes)


class GridPositionEmbedding(nn.Module):
    """Learned 2-D positions as row + column embeddings: () -> (rows*cols, d), row-major."""

    def __init__(self, rows: int, cols: int, dim: int) -> None:
        super().__init__()
        self.row = nn.Embedding(rows, dim)
        self.col = nn.Embedding(cols, dim)

    def forward(self) -> Tensor:
        return (self.row.weight[:, None] + self.col.weight[None, :]).flatten(0, 1)


class ContextAssembler(nn.Module):
    """Adds position and modality embeddings and concatenates depth, LiDAR and text tokens."""

    def __init__(self, dim: int, grid: int, num_scans: int) -> None:
        super().__init__()
        self.depth_pos = GridPositionEmbedding(grid, grid, dim)
        self.lidar_pos = nn.Embedding(num_scans, dim)
        self.modality = nn.Embedding(3, dim)

    def forward(self, depth: Tensor, lidar: Tensor, text: Tensor) -> Tensor:
        """(B, 49, d), (B, 51, d), (B, 1, d) -> (B, 101, d)."""
        parts = (depth + self.depth_pos(), lidar + self.lidar_pos.weight[: lidar.shape[1]], text)
        return torch.cat([p + self.modality.weight[i] for i, p in enumerate(parts)], dim=1)


class DecoderLayer(nn.Module):
    """DETR post-norm decoder layer; ``query_pos`` is added to the queries of both attentions."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_dim), nn.ReLU(), Dropout(dropout), nn.Linear(ffn_dim, dim))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))
        self.dropout = Dropout(dropout)

    def forward(self, tgt: Tensor, query_pos: Tensor, memory: Tensor) -> Tensor:
        q = tgt + query_pos
        tgt = self.norms[0](tgt + self.dropout(attend(self.self_attn, q, q, tgt)))
        attended = attend(self.cross_attn, tgt + query_pos, memory, memory)
        tgt = self.norms[1](tgt + self.dropout(attended))
        return self.norms[2](tgt + self.dropout(self.ffn(tgt)))


class FiLM(nn.Module):
    """Feature-wise affine modulation by the instruction: ``x * (1 + gamma) + beta``.

    Zero-initialised, so it starts as the identity and the instruction's say grows
    with training; applied after every decoder layer, it cannot be routed around.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(dim, 2 * dim)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, x: Tensor, condition: Tensor) -> Tensor:
        """x (B, T, d), condition (B, 1, d) -> (B, T, d)."""
        gamma, beta = self.linear(condition).chunk(2, dim=-1)
        return x * (1.0 + gamma) + beta


Decoded = tuple[Tensor, Tensor, Tensor | None, Mixture | None]  # mu, log_var (B, T, 3); running logit (B, T) or
# None; the candidates with a mixture head (mu and log_var are then the highest-scoring one's), else None


Quantities = tuple[Tensor, Tensor]  # the numeral reader's units (B, N) and scaled values (B, N)


def _running(head: nn.Module | None, h: Tensor, mu: Tensor, quantities: Quantities | None) -> Tensor | None:
    return None if head is None else head(h, mu, quantities)  # (B, T)


def _read_out(head: nn.Module, running: nn.Module | None, h: Tensor, quantities: Quantities | None) -> Decoded:
    """Step states (B, T, d) -> the plan, its running logits and, with a mixture head, its candidates."""
    out = head(h)
    mixture = out if isinstance(out, Mixture) else None
    mu, log_var = select_mode(mixture) if mixture is not None else out
    return mu, log_var, _running(running, h, mu, quantities), mixture


class TransformerDecoder(nn.Module):
    """Learnable queries attending to the context: (B, N, d) -> mu, log_var (B, T, 3), running (B, T) | None.

    With ``film``, the instruction modulates the queries after every layer.
    """

    def __init__(
        self,
        *,
        dim: int,
        heads: int,
        layers: int,
        dropout: float,
        num_steps: int,
        ffn_dim: int = 2048,
        film: bool = False,
        modes: int = 1,
    ) -> None:
        super().__init__()
        self.queries = nn.Embedding(num_steps, dim)
        self.layers = nn.ModuleList(DecoderLayer(dim, heads, ffn_dim, dropout) for _ in range(layers))
        self.film = nn.ModuleList(FiLM(dim) for _ in range(layers)) if film else None
        self.head = build_head(dim, modes)
        self.running: nn.Module | None = None  # the stop head, set by build_decoder

    def forward(self, context: Tensor, instruction: Tensor, quantities: Quantities | None = None) -> Decoded:
        """context (B, N, d), instruction (B, 1, d): the projected text token; ``quantities`` for a
        stop head that reads them."""
        query_pos = self.queries.weight.unsqueeze(0).expand(context.shape[0], -1, -1)  # (B, T, d)
        tgt = instruction.expand_as(query_pos)  # every query starts from the instruction
        for i, layer in enumerate(self.layers):
            tgt = layer(tgt, query_pos, context)
            if self.film is not None:
                tgt = self.film[i](tgt, instruction)
        return _read_out(self.head, self.running, tgt, quantities)


class TextAdapter(nn.Module):
    """Trainable pathway from frozen per-token text features to ``num_tokens`` context tokens.

    A linear map to the model width, ``layers`` Transformer encoder layers over the
    instruction's tokens (padding masked), then attention pooling by ``num_tokens``
    learned queries: (B, L, H), mask (B, L) -> (B, num_tokens, d). Where [CLS] pooling
    keeps one fixed summary, the adapter learns which words carry the task (the
    direction, the distance, the angle) from the backbone's contextual token states.
    """

    def __init__(self, in_dim: int, dim: int, *, heads: int, layers: int, num_tokens: int, dropout: float) -> None:
        super().__init__()
        self.inp = Projection(in_dim, dim, dropout)
        layer = nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.queries = nn.Parameter(torch.randn(num_tokens, dim) * dim**-0.5)
        self.pool = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.norm = nn.LayerNorm(dim)

    def forward(self, states: Tensor, mask: Tensor) -> Tensor:
        pad = ~mask  # (B, L) True where padded
        h = self.encoder(self.inp(states), src_key_padding_mask=pad)  # (B, L, d)
        queries = self.queries.unsqueeze(0).expand(len(states), -1, -1)  # (B, K, d)
        pooled = self.pool(queries, h, h, key_padding_mask=pad, need_weights=False)[0]
        return self.norm(pooled + queries)  # (B, K, d)


class SentenceAdapter(nn.Module):
    """Trainable pathway from the instruction's mean-pooled token states to ``num_tokens`` context tokens.

    The mean of the backbone's token states is the sentence embedding all-MiniLM-L6-v2 is
    trained for; the adapter reads nothing else, so it cannot key on one word's state as
    the ``TextAdapter``'s attention can. An MLP:
    (B, L, H), mask (B, L) -> mean (B, H) -> (B, d) -> GELU -> (B, num_tokens, d), LayerNorm.
    """

    def __init__(self, in_dim: int, dim: int, *, num_tokens: int, dropout: float) -> None:
        super().__init__()
        self.inp = Projection(in_dim, dim, dropout)
        self.out = nn.Linear(dim, num_tokens * dim)
        self.norm = nn.LayerNorm(dim)
        self.num_tokens = num_tokens

    def forward(self, states: Tensor, mask: Tensor) -> Tensor:
        hidden = F.gelu(self.inp(pool(states, mask, "mean")))  # (B, d)
        return self.norm(self.out(hidden).view(len(states), self.num_tokens, -1))  # (B, K, d)


class LSTMDecoder(nn.Module):
    """Autoregressive LSTM: (B, N, d) -> mu, log_var (B, T, 3).

    Step t reads the previous predicted mean (zeros at t = 0) and an attention-pooled
    context vector plus the instruction token; the attention query is the previous
    LSTM output (the instruction token at t = 0).
    """

    def __init__(
        self, *, dim: int, heads: int, layers: int, dropout: float, num_steps: int
    ) -> None:
        super().__init__()
        self.attend = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.inp = nn.Linear(dim + 3, dim)
        self.lstm = nn.LSTM(dim, dim, num_layers=layers, batch_first=True, dropout=dropout if layers > 1 else 0.0)
        self.dropout = Dropout(dropout)
        self.head = GaussianHead(dim)
        self.running: nn.Module | None = None  # the stop head, set by build_decoder
        self.num_steps = num_steps

    def forward(self, context: Tensor, instruction: Tensor, quantities: Quantities | None = None) -> Decoded:
        """context (B, N, d), instruction (B, 1, d): the projected text token, the first
        attention query and part of every step's input."""
        query = instruction  # (B, 1, d)
        prev_mu = context.new_zeros(context.shape[0], 1, 3)
        state = None
        mus, log_vars, outputs = [], [], []
        for _ in range(self.num_steps):
            pooled = self.attend(query, context, context, need_weights=False)[0]  # (B, 1, d)
            step_input = torch.cat([pooled + instruction, prev_mu], dim=-1)  # the instruction at every step
            query, state = self.lstm(self.inp(step_input), state)
            outputs.append(self.dropout(query))
            prev_mu, log_var = self.head(outputs[-1])
            mus.append(prev_mu)
            log_vars.append(log_var)
        mu = torch.cat(mus, dim=1)
        return mu, torch.cat(log_vars, dim=1), _running(self.running, torch.cat(outputs, dim=1), mu, quantities), None


def build_decoder(cfg: TrajectoryConfig, world: WorldConfig, num_steps: int = keys.HORIZON) -> nn.Module:
    """The decoder of ``cfg``, its stop head made last (as the decoders' own last module)."""
    if cfg.decoder == "transformer":
        decoder: nn.Module = TransformerDecoder(
            dim=cfg.dim,
            heads=cfg.heads,
            layers=cfg.layers,
            dropout=cfg.dropout,
            num_steps=num_steps,
            ffn_dim=cfg.ffn_dim,
            film=cfg.film,
            modes=cfg.modes,
        )
    else:
        decoder = LSTMDecoder(
            dim=cfg.dim, heads=cfg.heads, layers=cfg.layers, dropout=cfg.dropout, num_steps=num_steps
        )
    decoder.running = build_stop_head(
        cfg.dim, enabled=cfg.stop_head, progress=cfg.stop_progress, dt=world.dt, v_max=world.v_max,
        w_max=world.w_max, max_numerals=MAX_NUMERALS, length=cfg.stop_length, count=cfg.stop_count,
    )  # fmt: skip
    return decoder


class TrajectoryModel(nn.Module):
    """forward(batch) -> {"mu": (B,T,3), "log_var": (B,T,3), "running_logit": (B,T) | None,
    "embeddings": {modality: (B,dim)}}.

    The batch needs "instruction", "lidar" and "depth" or precomputed "depth_features"
    (B, 512, 7, 7); "actions" and "mask" only when "action" is a contrastive modality.
    """

    def __init__(
        self,
        text: TextEncoder,
        depth: DepthEncoder,
        lidar: LidarEncoder,
        decoder: nn.Module,
        *,
        dim: int,
        tau: float,
        action: ActionEncoder | None = None,
        contrastive_modalities: tuple[str, ...] = (),
        dropout: float = 0.1,
        text_adapter: TextAdapter | SentenceAdapter | None = None,
        sentence: Projection | None = None,
        numerals: NumeralTokens | None = None,
        text_noise: float = 0.0,
        token_dropout: float = 0.0,
        image_size: int = keys.IMAGE_SIZE,
        num_scans: int = keys.NUM_SCANS,
    ) -> None:
        super().__init__()
        if "action" in contrastive_modalities and action is None:
            raise ValueError("an ActionEncoder is needed for an 'action' contrastive modality")
        self.text, self.depth, self.lidar, self.action = text, depth, lidar, action
        self.text_adapter, self.sentence, self.numerals, self.text_noise = text_adapter, sentence, numerals, text_noise
        self.token_dropout = token_dropout
        in_dims = {"depth": depth.out_dim, "lidar": lidar.out_dim}
        if text_adapter is None:
            in_dims["text"] = text.out_dim
        if action is not None:
            in_dims["action"] = action.out_dim
        self.proj = nn.ModuleDict({m: Projection(d, dim, dropout) for m, d in in_dims.items()})
        self.context = ContextAssembler(dim, image_size // RESNET_STRIDE, num_scans)
        self.decoder = decoder
        self.contrastive_modalities = contrastive_modalities
        self.register_buffer("log_logit_scale", torch.tensor(math.log(1.0 / tau)))

    def logit_scale(self) -> Tensor:
        """The fixed InfoNCE scale 1/tau of the contrastive regulariser."""
        return self.log_logit_scale.exp()

    def tokens(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Projected tokens per modality, before position embeddings."""
        fmap = self.depth.batch_feature_map(batch)
        tokens = {
            "depth": self.proj["depth"](self.depth.tokens(fmap)),  # (B, 49, d)
            "lidar": self.proj["lidar"](self.lidar(batch["lidar"])),  # (B, 51, d)
            "text": self.text_tokens(batch["instruction"]),  # (B, K, d)
        }
        if isinstance(self.decoder.running, ProgressStopHead):  # the stop head reads the quantities too
            units, values = numeral_features(batch["instruction"], self.decoder.running.max_numerals)
            tokens["numeral_units"], tokens["numeral_values"] = units.to(fmap.device), values.to(fmap.device)
        return tokens

    def text_tokens(self, instructions: Sequence[str]) -> Tensor:
        """The instruction's context tokens: (B, K, d); K = 1 for [CLS] pooling alone, plus the
        sentence token and the numeral tokens where the model has them."""
        if self.text_adapter is None:
            parts = [self.proj["text"](self.text(instructions)).unsqueeze(1)]  # (B, 1, d)
        if self.text_adapter is not None or self.sentence is not None:
            states, mask = self.noisy_token_states(instructions)
        if self.text_adapter is not None:
            parts = [self.text_adapter(states, mask)]  # (B, K, d)
        if self.sentence is not None:
            parts.append(self.sentence(pool(states, mask, "mean")).unsqueeze(1))  # (B, 1, d)
        if self.numerals is not None:
            parts.append(self.numerals.encode(instructions))  # (B, N, d)
        return torch.cat(parts, dim=1)

    def noisy_token_states(self, instructions: Sequence[str]) -> tuple[Tensor, Tensor]:
        """The backbone's token states (B, L, H) and mask (B, L), in training with ``text_noise``
        and with each token but the first ([CLS]) dropped with probability ``token_dropout``."""
        states, mask = self.text.token_states(instructions)
        if self.training and self.text_noise > 0:
            states = states + self.text_noise * torch.randn_like(states) * mask.unsqueeze(-1)
        if self.training and self.token_dropout > 0:
            keep = torch.rand(mask.shape, device=mask.device) >= self.token_dropout  # (B, L)
            keep[:, 0] = True  # every instruction keeps a token
            mask = mask & keep
            states = states * mask.unsqueeze(-1)
        return states, mask

    def embeddings(self, tokens: Mapping[str, Tensor], batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Unit embeddings of the contrastive modalities, (B, d) each."""
        out = {}
        for m in self.contrastive_modalities:
            if m == "action":
                pooled = self.proj["action"](self.action(batch["actions"], batch["mask"]))
            else:
                pooled = tokens[m].mean(dim=1)
            out[m] = F.normalize(pooled, dim=-1)
        return out

    def decode(self, tokens: Mapping[str, Tensor]) -> Decoded:
        """Projected tokens -> mu, log_var (B, T, 3), the running logit (B, T) (None without a stop head)
        and the candidates (None without a mixture head)."""
        context = self.context(tokens["depth"], tokens["lidar"], tokens["text"])  # (B, 100 + K, d)
        quantities = (tokens["numeral_units"], tokens["numeral_values"]) if "numeral_units" in tokens else None
        return self.decoder(context, tokens["text"].mean(dim=1, keepdim=True), quantities)

    def plan(self, batch: Mapping[str, Any]) -> Plan:
        """The plan alone, with its stop step: no contrastive embeddings, so no expert actions needed."""
        mu, log_var, running, _ = self.decode(self.tokens(batch))
        return Plan(mu, log_var, full_length(mu) if running is None else stop_from_running(running))

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        tokens = self.tokens(batch)
        mu, log_var, running, mixture = self.decode(tokens)
        out = {"mu": mu, "log_var": log_var, "running_logit": running, "embeddings": self.embeddings(tokens, batch)}
        return out if mixture is None else {**out, "mixture": mixture}


def build_trajectory_model(params: Params, *, text: TextEncoder | None = None) -> TrajectoryModel:
    """The trajectory model of ``params``; ``text`` replaces the encoder named by ``text.model``.

    ``trajectory.freeze_vision`` freezes the ResNet-18 backbone (kept in eval mode).
    """
    cfg = params.trajectory
    modalities = pair_modalities(cfg.contrastive_pairs)
    text = text if text is not None else build_text_encoder(params.text, pooling="cls")
    return TrajectoryModel(
        text,
        build_depth_encoder(params.vision, freeze=cfg.freeze_vision),
        build_lidar_encoder(params.lidar),
        build_decoder(cfg, params.world),
        dim=cfg.dim,
        tau=params.tau,
        action=ActionEncoder(params.embedding.action_hidden) if "action" in modalities else None,
        contrastive_modalities=modalities,
        dropout=cfg.dropout,
        text_adapter=build_text_adapter(cfg, text.out_dim),
        sentence=Projection(text.out_dim, cfg.dim, cfg.dropout) if cfg.sentence_token else None,
        numerals=NumeralTokens(cfg.dim, cfg.numeral_tokens, cfg.dropout) if cfg.numeral_tokens else None,
        text_noise=cfg.text_noise,
        token_dropout=cfg.token_dropout,
    )


def build_text_adapter(cfg: TrajectoryConfig, in_dim: int) -> TextAdapter | SentenceAdapter | None:
    """The adapter of ``trajectory.text_pathway`` (``adapter`` or ``sentence``); None for the paper's [CLS] token."""
    if cfg.text_pathway == "cls":
        return None
    if cfg.text_pathway == "sentence":
        return SentenceAdapter(in_dim, cfg.dim, num_tokens=cfg.text_tokens, dropout=cfg.dropout)
    return TextAdapter(
        in_dim, cfg.dim, heads=cfg.heads, layers=cfg.text_layers, num_tokens=cfg.text_tokens, dropout=cfg.dropout
    )


def load_encoders_from_embedding(model: TrajectoryModel, embedding_state: Mapping[str, Tensor]) -> list[str]:
    """Initialise ``model``'s encoders from an ``EmbeddingModel`` state dict.

    Loads every entry under the shared encoder attributes (``text.``: the text
    backbone and its LayerNorm; ``depth.``: ResNet-18 and its LayerNorm; ``lidar.``:
    the conv or LSTM layers and LayerNorm; ``action.``: the action MLP) whose name
    and shape match. Projections, which map to a different width, are not loaded.
    Clears the text feature cache. Returns the names loaded, sorted.
    """
    own = model.state_dict()
    prefixes = tuple(f"{m}." for m in MODALITIES)  # encoder attributes are named by modality
    matched = {
        k: v for k, v in embedding_state.items() if k.startswith(prefixes) and k in own and own[k].shape == v.shape
    }
    model.load_state_dict(matched, strict=False)
    model.text.clear_cache()
    return sorted(matched)
