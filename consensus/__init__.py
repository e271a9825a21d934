"""Distributed GP map building (docs/algorithm.md §3-4): KL basis of the SE kernel, the E-dimensional GP
on un-normalised sums, consensus weights and the comm graph, per-agent nodes with their GP-state
messages and transports, the signal field and the virtual sensor. numpy + scipy only; float64.

Public API (arrays may carry any leading batch dims "..."; N agents, E basis functions, M targets):

  basis:    SEKernel(signal_var=1.0, lengthscale_sq=0.05)
            kl_basis(kernel=SEKernel(), dim=40, n_quadrature=128, n_1d=12) -> KLBasis   (cached)
            KLBasis.features(points (..., 2)) -> (..., E);  .eigenvalues (E,);  .dim
            KLBasis.prior_variance(points) / .truncation_residual(points) -> (...,)
  grid:     MapGrid(height=64, width=64): .xs (W,), .ys (H,), .points (H*W, 2) row-major,
            .image(values (..., H*W)) -> (..., H, W).  x_c = -1 + (c + 0.5) * 2 / W, y_r likewise.
  gp:       GPConfig(noise_var=0.01, var_mode="paper"|"model")
            GPSums(matrix (..., E, E), vector (..., E), samples (...,)); GPSums.zeros(shape, E)
            accumulate(sums, features (..., K, E), y (..., K), mask=None); mix(W (..., N, N), matrix, vector)
            merge_states(matrix (B, E, E), vector (B, E), W (B, S), sources=None)   (flight nodes: batch-exact)
            posterior(basis, matrix, vector, team_size, noise_var) -> Posterior
            predict_points(basis, post, points, var_mode) -> mean, std
            GridProjector(basis, grid).maps(post, var_mode) -> mean, std (..., H, W);
            grid_projector(basis, grid) (cached)
  team:     GPTeam(n_agents, batch_shape=(), basis=None, config=GPConfig())   (batched, training)
            .fuse(positions (..., N, 2), y (..., N), measured=None (..., N) bool)
            .fuse_features(features (..., N, E), y, measured=None)
            .consensus(weights (..., N, N), rounds=1)
            .maps(grid) -> mean, std (..., N, H, W);  .predict(points (P, 2)) -> (..., N, P) x2
            .reset(envs=None (batch bool));  .join(agents (..., N));  .drop(agents (..., N))
            .active (..., N) bool;  .team_size (..., N);  .network_sums() -> (..., E, E), (..., E)
  graph:    comm_graph(positions (..., N, 2), d_comm=2.0, active=None, link_loss=0.0, rng=None)
              -> adjacency (..., N, N) bool  (|x_i - x_j| < d_comm strictly, no self loops)
            metropolis_weights(adj); max_degree_weights(adj, team_size=None);
            consensus_weights(adj, rule="metropolis"|"max_degree") -> W (..., N, N)
  field:    GaussianIntensity(width_sq=0.06); SignalField(positions (..., M, 2), amplitudes=1.0,
              intensity=GaussianIntensity(), motion=None): .value(points (..., K, 2)) -> (..., K),
              .step(dt), .positions;  motions: StaticTargets(), ConstantVelocity(velocities (..., M, 2)),
              Waypoints(waypoints (..., M, P, 2), speed=0.05)
  node:     GPNode(agent_id, roster, basis=None, config=GPConfig(), team_size=None)   (ground station)
            .fuse(x (K, 2) | (2,), y (K,) | float);  .fuse_features(Phi (K, E), y (K,));  .to_message(t_ns)
            .merge(messages [GPStateMessage | bytes], weights {neighbour_id: W_ij}, min_t_ns=None)
              -> merged count;  .publish(transport, t_ns);  .receive_and_merge(transport, weights, min_t_ns=None)
            .maps(grid) -> mean, std (H, W);  .predict(points (P, 2));  .rejected Counter;  .team_size
  message:  GPStateMessage(sender, sample_count, sums_upper (E(E+1)/2,), vector (E,), t_ns, version=1)
            .from_state(sender, sample_count, matrix, vector, t_ns); .matrix(); .validate(E);
            .encode() -> bytes;  GPStateMessage.decode(bytes);  MessageError.reason in REJECT_REASONS
  transport: Transport (ABC: publish(message), receive(senders) -> [bytes]);
            InProcessBus(); InProcessTransport(bus, agent_id)
  evaluation: map_rmse(estimate, reference) -> float; peak_locations(image (H, W), grid, count,
            exclusion=0.3) -> (count, 2); matched_distances(a (P, 2), b (Q, 2)) -> (min(P, Q),)
  exact:    ExactGP(kernel, noise_var, points (n, 2), y (n,)).predict(points) -> mean, std
  sensor:   VirtualSensor(field, agent_ids, noise_std=0.1, seed=0).measure(positions (..., N, 2)) -> (..., N)
  Fig. 2:   sensor_array.run_sensor_array(SensorArrayConfig()) -> SensorArrayResult;
            plotting.plot_sensor_array(result, path) (matplotlib: import cfswarm.consensus.plotting yourself)
"""

from .basis import KLBasis, SEKernel, kl_basis
from .evaluation import map_rmse, matched_distances, peak_locations
from .exact import ExactGP
from .field import ConstantVelocity, GaussianIntensity, SignalField, StaticTargets, TargetMotion, Waypoints
from .gp import (
    GPConfig,
    GPSums,
    GridProjector,
    Posterior,
    accumulate,
    grid_projector,
    merge_states,
    mix,
    posterior,
    predict_points,
)
from .graph import comm_graph, consensus_weights, max_degree_weights, metropolis_weights
from .grid import MapGrid
from .message import REJECT_REASONS, GPStateMessage, MessageError
from .node import GPNode
from .sensor import VirtualSensor
from .team import GPTeam
from .transport import InProcessBus, InProcessTransport, Transport

__all__ = [
    "REJECT_REASONS",
    "ConstantVelocity",
    "ExactGP",
    "GPNode",
    "GPStateMessage",
    "InProcessBus",
    "InProcessTransport",
    "MessageError",
    "Transport",
    "GPConfig",
    "GPSums",
    "GPTeam",
    "GaussianIntensity",
    "GridProjector",
    "KLBasis",
    "MapGrid",
    "Posterior",
    "SEKernel",
    "SignalField",
    "StaticTargets",
    "TargetMotion",
    "VirtualSensor",
    "Waypoints",
    "accumulate",
    "comm_graph",
    "grid_projector",
    "consensus_weights",
    "kl_basis",
    "map_rmse",
    "matched_distances",
    "peak_locations",
    "max_degree_weights",
    "metropolis_weights",
    "merge_states",
    "mix",
    "posterior",
    "predict_points",
]
