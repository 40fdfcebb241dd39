# PointMaze (paper "Maze"): 5 training layouts, unseen evaluation layouts. Everything else about
# the task (target-speed bound 5, velocity input, 200-step episodes, ...) is written once, in
# torchrl_jepa.tasks (get_task("maze")).
name: maze
episode_length: null  # null: the task's (200)
split: test  # test: the paper's protocol (held-out evaluation mazes) | validation: model selection (data of 4 training mazes, evaluated on the fifth)
