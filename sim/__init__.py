"""Closed-loop simulation in the synthetic world (``artemis sim``): any planner drives a scenario
of a generated log, its plans tracked by the scorer's LQR tracker on the kinematic bicycle, with
non-reactive or reactive traffic and an explicit planner latency, scored by nuPlan's
closed-loop score (CLS-NR / CLS-R)."""
