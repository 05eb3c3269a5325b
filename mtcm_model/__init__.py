"""PyTorch models of Magassouba et al.: MTCM, MTCM-GAN and the Classic baseline."""
