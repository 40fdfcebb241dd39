# Wall, small actions (paper WS). Everything else about the task (action bound 1.8, 200-step
# episodes, planner preset, ...) is written once, in torchrl_jepa.tasks (get_task("ws")).
name: ws
layout: fixed  # fixed: PLDM's single layout (wall x 32, door y 10) | random: a layout per trajectory, evaluated on held-out layouts | validation: random's selection split (evaluated on train layouts kept out of the data)
episode_length: null  # null: the task's (WS 200)
noise: 0.0  # σ (px) of Gaussian noise on every executed step, in the data and in evaluation (0: deterministic)
door_closed: 0.0  # probability that the door is closed for a whole trajectory / episode (unseen: drawn open; 0: always open)
train_layouts: 0  # random / validation: the data from this many of the train layouts only (a fixed seeded subset; 0: all of them)
