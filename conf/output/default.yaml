# json: where the result goes; null = result.json in the Hydra run folder.
json: null
preview: false
