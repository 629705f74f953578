# raw desired input, no safety filter (quoted: a bare `off` is YAML 1.1 for false)
name: "off"
