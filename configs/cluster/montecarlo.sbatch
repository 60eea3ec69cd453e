#!/usr/bin/env bash
# vouch montecarlo as a Slurm job array: one shard per array task, each into its own folder on
# a shared file system; merge them when all are done. Submit with
#   sbatch --array=0-7 configs/cluster/montecarlo.sbatch
#   sbatch --dependency=afterok:<jobid> --wrap 'vouch montecarlo merge mc/shard-* --out mc/merged'
# The array must be 0..N-1 (the task id is the shard index, the task count N). Every task flies
# the same run (the same flags), so the merged summary is the single-machine run's.
#SBATCH --job-name=vouch-mc
#SBATCH --cpus-per-task=2
#SBATCH --mem=2G
#SBATCH --time=01:00:00
#SBATCH --output=vouch-mc-%A_%a.log
set -euo pipefail
I=${SLURM_ARRAY_TASK_ID:?submit as an array: sbatch --array=0-N ...}
N=${SLURM_ARRAY_TASK_COUNT:?submit as an array: sbatch --array=0-N ...}
OUT=${VOUCH_MC_OUT:-$PWD/mc}
FLIGHTS=${VOUCH_MC_FLIGHTS:-420}
# extra flags for every shard alike (e.g. "--detectors orb,mef --lighting noon,sunset")
read -r -a EXTRA <<< "${VOUCH_MC_ARGS:-}"
exec vouch montecarlo --flights "$FLIGHTS" "${EXTRA[@]}" \
  --shard "$I/$N" --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$OUT/shard-$I"
