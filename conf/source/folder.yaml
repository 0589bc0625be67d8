# A recorded session in the open folder format (docs/recording-format.md).
kind: folder
path: ???
