# The zstl pipeline. Every path is named here, once, and passed to `zstl <stage>`.
stages:
  generate:
    cmd: zstl generate --params params.yaml --out data/generated --metrics logs/generate.json --timings logs/timings/generate.json
    deps:
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/generation.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/inference/__init__.py
      - src/zstl/schema/__init__.py
      - src/zstl/schema/families.py
      - src/zstl/schema/keys.py
      - src/zstl/schema/modalities.py
      - src/zstl/sim/__init__.py
      - src/zstl/sim/geometry.py
      - src/zstl/sim/instructions.py
      - src/zstl/sim/kinematics.py
      - src/zstl/sim/samples.py
      - src/zstl/sim/scene.py
      - src/zstl/sim/sensors.py
      - src/zstl/sim/tasks.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/generate.py
    params:
      - seed
      - world
      - lidar.num_rays
      - lidar.max_range
    outs:
      - data/generated
      - logs/generate.json:
          cache: false

  split:
    cmd: zstl split --params params.yaml --data data/generated/main --out data/split --metrics logs/split.json
    deps:
      - data/generated/main
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core/__init__.py
      - src/zstl/core/atomic.py
      - src/zstl/core/errors.py
      - src/zstl/core/inputs.py
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/data/splits.py
      - src/zstl/inference/__init__.py
      - src/zstl/schema/__init__.py
      - src/zstl/schema/families.py
      - src/zstl/schema/keys.py
      - src/zstl/schema/modalities.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/split.py
    params:
      - seed
      - split
      - world.shard_size
    outs:
      - data/split
      - logs/split.json:
          cache: false

  train-embedding:
    cmd: >-
      zstl train-embedding --params params.yaml --train data/split/train --val data/split/val
      --out models/embedding --log-csv logs/train_embedding.csv
    deps:
      - data/split/train
      - data/split/val
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/inference/__init__.py
      - src/zstl/models
      - src/zstl/schema/__init__.py
      - src/zstl/schema/families.py
      - src/zstl/schema/keys.py
      - src/zstl/schema/modalities.py
      - src/zstl/sim/__init__.py
      - src/zstl/sim/execution.py
      - src/zstl/sim/geometry.py
      - src/zstl/sim/kinematics.py
      - src/zstl/sim/scene.py
      - src/zstl/sim/stored.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/train_embedding.py
      - src/zstl/tracking
      - src/zstl/training/__init__.py
      - src/zstl/training/batches.py
      - src/zstl/training/distributed.py
      - src/zstl/training/job.py
      - src/zstl/training/loop.py
      - src/zstl/training/losses.py
      - src/zstl/training/objectives.py
    params:
      - seed
      - text
      - vision
      - lidar
      - embedding
      - tau
    outs:
      - models/embedding
      - logs/train_embedding.csv:
          cache: false

  train-trajectory:
    cmd: >-
      zstl train-trajectory --params params.yaml --train data/split/train --val data/split/val
      --embedding models/embedding --out models/trajectory --log-csv logs/train_trajectory.csv
    deps:
      - data/split/train
      - data/split/val
      - models/embedding
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/inference/__init__.py
      - src/zstl/models
      - src/zstl/schema/__init__.py
      - src/zstl/schema/families.py
      - src/zstl/schema/keys.py
      - src/zstl/schema/modalities.py
      - src/zstl/sim/__init__.py
      - src/zstl/sim/execution.py
      - src/zstl/sim/geometry.py
      - src/zstl/sim/instructions.py
      - src/zstl/sim/kinematics.py
      - src/zstl/sim/scene.py
      - src/zstl/sim/sensors.py
      - src/zstl/sim/stored.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/train_trajectory.py
      - src/zstl/tracking
      - src/zstl/training
    params:
      - seed
      - text
      - vision
      - lidar
      - trajectory
      - w_t
      - w_coll
      - w_c
      - w_pose
      - w_stop
      - w_mode
      - tau
      - world.robot_radius
      - world.dt
      - world.v_max
      - world.w_max
      - embedding.action_hidden
    outs:
      - models/trajectory
      - logs/train_trajectory.csv:
          cache: false

  evaluate:
    cmd: >-
      zstl evaluate --params params.yaml --train data/split/train --val data/split/val --test data/split/test
      --zs-instructions data/generated/zs_instructions --zs-layouts data/generated/zs_layouts
      --zs-values data/generated/zs_values --zs-val data/generated/zs_val
      --trajectory models/trajectory --embedding models/embedding
      --trajectory-metrics metrics/trajectory.json --safety-metrics metrics/safety.json
      --reference-metrics metrics/reference.json --embedding-metrics metrics/embedding.json
      --out eval --timings logs/timings/evaluate.json
    deps:
      - data/split/val
      - data/split/test
      - data/split/train
      - data/generated/zs_instructions
      - data/generated/zs_layouts
      - data/generated/zs_values
      - data/generated/zs_val
      - models/trajectory
      - models/embedding
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/evaluation
      - src/zstl/inference
      - src/zstl/models/__init__.py
      - src/zstl/models/attention.py
      - src/zstl/models/checkpoint.py
      - src/zstl/models/dropout.py
      - src/zstl/models/embedding.py
      - src/zstl/models/encoders.py
      - src/zstl/models/numerals.py
      - src/zstl/models/stop.py
      - src/zstl/models/text.py
      - src/zstl/models/trajectory.py
      - src/zstl/reporting/__init__.py
      - src/zstl/reporting/plan_figure.py
      - src/zstl/reporting/render.py
      - src/zstl/schema
      - src/zstl/sim/__init__.py
      - src/zstl/sim/execution.py
      - src/zstl/sim/geometry.py
      - src/zstl/sim/instructions.py
      - src/zstl/sim/kinematics.py
      - src/zstl/sim/scene.py
      - src/zstl/sim/scene_json.py
      - src/zstl/sim/sensors.py
      - src/zstl/sim/stored.py
      - src/zstl/sim/tasks.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/evaluate.py
      - src/zstl/tracking
      - src/zstl/training/__init__.py
      - src/zstl/training/losses.py
    params:
      - seed
      - evaluate
      - world.dt
      - world.v_max
      - world.w_max
      - world.robot_radius
      - world.arena_size
      - world.collision_substeps
      - world.camera
      - lidar.num_rays
      - lidar.max_range
      - safety
    outs:
      - eval
    metrics:
      # The headline only, so that `dvc exp show` fits it; every table is eval/tables.json,
      # every metric eval/summary.json. Timings are in MLflow and logs/timings/ (outside DVC:
      # the same params, data and code give the same bytes in every output).
      - metrics/trajectory.json:
          cache: false
      - metrics/safety.json:
          cache: false
      - metrics/reference.json:
          cache: false
      - metrics/embedding.json:
          cache: false

  plot:
    cmd: >-
      zstl plot --params params.yaml --eval eval
      --train-trajectory-log logs/train_trajectory.csv --train-embedding-log logs/train_embedding.csv
      --split-metrics logs/split.json --generate-metrics logs/generate.json
      --report plots/report.md --per-category plots/per_category.csv
      --template plots/dvc_plots_template.html --figures plots/figures
    deps:
      - eval
      - logs/split.json
      - logs/generate.json
      - logs/train_trajectory.csv
      - logs/train_embedding.csv
      - src/zstl/__init__.py
      - src/zstl/cli.py
      - src/zstl/config
      - src/zstl/core/__init__.py
      - src/zstl/core/atomic.py
      - src/zstl/core/errors.py
      - src/zstl/core/inputs.py
      - src/zstl/data/__init__.py
      - src/zstl/data/checks.py
      - src/zstl/data/errors.py
      - src/zstl/data/manifest.py
      - src/zstl/data/reader.py
      - src/zstl/data/shards.py
      - src/zstl/inference
      - src/zstl/models/__init__.py
      - src/zstl/models/attention.py
      - src/zstl/models/checkpoint.py
      - src/zstl/models/dropout.py
      - src/zstl/models/embedding.py
      - src/zstl/models/encoders.py
      - src/zstl/models/numerals.py
      - src/zstl/models/stop.py
      - src/zstl/models/text.py
      - src/zstl/models/trajectory.py
      - src/zstl/reporting
      - src/zstl/schema
      - src/zstl/sim/__init__.py
      - src/zstl/sim/execution.py
      - src/zstl/sim/geometry.py
      - src/zstl/sim/instructions.py
      - src/zstl/sim/kinematics.py
      - src/zstl/sim/scene.py
      - src/zstl/sim/scene_json.py
      - src/zstl/sim/sensors.py
      - src/zstl/sim/stored.py
      - src/zstl/stages/__init__.py
      - src/zstl/stages/plot.py
      - src/zstl/tracking
    params:
      - plot
    outs:
      - plots/report.md
      - plots/per_category.csv
      - plots/dvc_plots_template.html
    plots:
      - plots/figures

# The planner in DVC's model registry convention (`dvc artifacts get . zstl-planner`, DVC Studio):
# the same checkpoint that evaluate registers in MLflow as zstl-planner (`@candidate` for the
# workspace), whose version carries the DVC hash of models/trajectory.
artifacts:
  zstl-planner:
    path: models/trajectory
    type: model
    desc: Instruction-following trajectory planner (depth, LiDAR and text to a 50-step plan that says when it stops)
    labels:
      - trajectory-planner
      - pytorch

# `dvc plots show` / `dvc plots diff`: the training curves and the per-category bars, drawn
# from the outputs above; .dvc/config points the page at plot's offline template.
plots:
  - trajectory_total_loss:
      title: Trajectory model, total loss per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_total, val_total]
      y_label: total loss
  - trajectory_nll:
      title: Trajectory model, Gaussian NLL per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_nll, val_nll]
      y_label: NLL
  - trajectory_collision_loss:
      title: Trajectory model, collision loss per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_collision, val_collision]
      y_label: collision loss
  - embedding_total_loss:
      title: Embedding model, total loss per epoch
      x: epoch
      y:
        logs/train_embedding.csv: [train_total, val_total]
      y_label: total loss
  - per_category_pose_success:
      title: Test pose success per category, model against the blind baseline (%)
      template: grouped_bar_horizontal
      x: pose_success_pct
      y:
        plots/per_category.csv: category
      x_label: pose success (%)
