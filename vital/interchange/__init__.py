"""Data interchange: LeRobotDataset v3.0 export, import and validation (`lerobot`, `export`,
`importer`), MP4 through FFmpeg (`video`), and a viewer of an episode bag for a person (`viewer`)."""
