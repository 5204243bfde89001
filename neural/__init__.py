"""Neural encoder-decoder controllers; see the neural issue."""
