#!/usr/bin/env bash
# A Monte Carlo study on several machines with SLURM: one task per node, every task the
# same command on a shared filesystem; jax.distributed reads the cluster from SLURM.
#
#   sbatch scripts/montecarlo.slurm configs/studies/design1_blackout.toml 10000 /shared/mc1
#
#SBATCH --job-name=formation-mc
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=32
#SBATCH --time=02:00:00
set -euo pipefail
CONFIG="$1"; N="$2"; OUT="$3"
export FORMATION_JAX_DISTRIBUTED=slurm
# several CPU devices per node: the scenario axis is sharded across them too
export XLA_FLAGS="--xla_force_host_platform_device_count=${SLURM_CPUS_PER_TASK:-1}"
srun formation-jax montecarlo "$CONFIG" --n "$N" --out "$OUT" --quiet
