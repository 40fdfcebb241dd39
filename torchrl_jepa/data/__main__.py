from torchrl_jepa.data.generate import main

main()
