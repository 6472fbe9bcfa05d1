"""The learnt behaviour space: the decoder ``g: Z -> Theta``, its file format, the latent envs whose
action is a code, and the evaluation of the space (performance recovery, landscapes)."""
