"""The learned collision distance: link SDF networks, the self-collision SVM, the CasADi twin."""
