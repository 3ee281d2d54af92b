"""Scenes shared by tests: the shipped meshes under a range of lights and materials."""

import jaxphong as jp

MESHES = {
    "spot": "meshes/spot.obj",
    "teapot": "meshes/teapot.obj",
    "suzanne": "meshes/suzanne.obj",
    "bunny": "meshes/stanford-bunny.obj",
}

CAMERAS = {
    "spot": {"eye": [2.2, 1.0, 2.6], "target": [0, 0.1, 0.15], "fovy_deg": 35, "near": 0.5, "far": 10},
    "teapot": {"eye": [0.5, 7.0, 3.0], "target": [0.2, 1.2, 0], "fovy_deg": 40, "near": 1, "far": 40},
    "suzanne": {"eye": [-2.5, 1.4, 10.0], "target": [-2.5, 1.25, 4.1], "fovy_deg": 30, "near": 1, "far": 40},
    "bunny": {"eye": [0.05, 0.15, 0.33], "target": [-0.017, 0.11, 0], "fovy_deg": 40, "near": 0.05, "far": 5},
}

LIGHTS = {
    "directional": [{"position": [0.3, 0.6, 1.0, 0], "ambient": [0.05, 0.05, 0.05, 1]}],
    "point": [{"position": [1.5, 2.0, 2.5, 1], "constant_attenuation": 0.6,
               "linear_attenuation": 0.2, "quadratic_attenuation": 0.1}],
    "spot": [{"position": [0.0, 3.0, 3.0, 1], "spot_direction": [0, -1, -1], "spot_cutoff": 25,
              "spot_exponent": 8, "diffuse": [1.2, 1.1, 1.0, 1]}],
    "several": [{"position": [0.3, 0.6, 1.0, 0], "diffuse": [0.5, 0.5, 0.6, 1], "specular": [0.4, 0.4, 0.4, 1]},
                {"position": [-2, 1, 2, 1], "diffuse": [0.6, 0.3, 0.2, 1], "linear_attenuation": 0.3},
                {"position": [2, 3, -1, 1], "spot_direction": [-1, -1, 0.5], "spot_cutoff": 40,
                 "spot_exponent": 2, "quadratic_attenuation": 0.05}],
}

MATERIAL = {"ambient": [0.3, 0.2, 0.1, 1], "diffuse": [0.7, 0.45, 0.3, 1],
            "specular": [0.6, 0.6, 0.6, 1], "shininess": 24}


def make(mesh="spot", lights="point", shading="gouraud", size=(160, 128), *, material=None,
         light_model=None, specular_model="blinn", scale_lights=None, **extra) -> jp.Scene:
    cam = CAMERAS[mesh]
    lights_spec = [dict(l) for l in LIGHTS[lights]]
    if scale_lights:  # move positional lights to the mesh's scale around its target
        for l in lights_spec:
            if l["position"][3] != 0:
                l["position"] = [cam["target"][i] + scale_lights * l["position"][i] for i in range(3)] + [1]
    data = {
        "image": {"width": size[0], "height": size[1]},
        "camera": cam,
        "mesh": {"path": MESHES[mesh]},
        "shading": shading,
        "specular_model": specular_model,
        "lights": lights_spec,
        "material": material or MATERIAL,
        **extra,
    }
    if light_model:
        data["light_model"] = light_model
    return jp.scene_from_dict(data, base_dir=jp.example_path("."), source=f"test scene {mesh}")
