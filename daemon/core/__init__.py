"""Pure math of the live path and of training alike: DSP, features, classifiers, decision
stage, the stream engine, adaptation and the model artifact. No I/O, no bus."""
