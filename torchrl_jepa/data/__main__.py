from torchrl_jepa.generate import main

main()
