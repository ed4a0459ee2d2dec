#!/bin/bash
# usage: chaos_cmd.sh LAUNCHER KILLS SEED STEPS WORKDIR
cd /work/main
export JAX_COMPILATION_CACHE_DIR=/tmp/chaos_jax_cache
export RAY_worker_niceness=0  # Ray workers stay at the nice 10 below, not 10 + 9
exec nice -n 10 .venv/bin/python -m pipeline.chaos --config configs/pipeline.py:cpu_small \
  --stage transition --stage evaluator --launcher "$1" --kills "$2" --seed "$3" \
  --set workdir="$5" \
  --set "train_records=/tmp/chaos_data/single/train/*.tfrecord.gz" --set valid_records=None \
  --set transition.config_name=muzero_single_player_cpu_small --set transition.unroll_steps=5 --set transition.num_steps="$4" \
  --set "transition.overrides={'batch_size': 16, 'unroll_steps': 5, 'checkpoint_every': 20, 'log_every': 1, 'tensorboard': False, 'model': {'hidden': 16, 'bottleneck': 8, 'action_blocks': 1, 'head_hidden': 16}}" \
  --set num_feeders=1 --set windows_per_item=4 --set replay_min_size=8 --set replay_max_size=2000 \
  --set feeder_max_items=400 --set replay_checkpoint_every_s=5.0 \
  --set "evaluator.opponents=['random']" --set evaluator.games_per_opponent=1 \
  --set evaluator.max_plies=12 --set evaluator.poll_s=2.0
