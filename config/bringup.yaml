# origami-bringup (make demo): one episode of a shipped checkpoint on the simulated arm.
# Node parameters come from config/nodes.yaml; the overrides below are applied on top of them for
# the demo only.
bringup:
  task: one_obstacle           # the default checkpoint is <checkpoints>/<task>/<design>
  design: coopt
  out: out/bringup             # episode recordings
  timeout_s: 180.0             # whole run, start-up included
  final_wait_s: 0.3            # after the last policy step, before reading the final state
  overrides:
    sim_node:
      # Fast heaters for the demo: the VSJ temperature lag is 5 s by default (config/thermal.yaml);
      # 0.1 s lets /stiffness_ready come within ~2 s and makes the joints settle exactly on the
      # design stiffness before the policy starts, as in the offline evaluation.
      tau: 0.1
      marker_rate_hz: 0.0      # nobody watches RViz in the demo
    stiffness_scheduler:
      settle_time: 1.0         # with tau 0.1 s: 10 time constants, stiffness error < 1e-4
