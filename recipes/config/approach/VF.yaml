# Table 1 row; losses and phases come from torchrl_jepa.approaches.APPROACHES
name: VF
