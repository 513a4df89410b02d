// SPDX-License-Identifier: GPL-3.0-or-later
// PRT Baker: bake many .blend files on Flamenco 3, one task per file.
//
// UNTESTED AGAINST A FLAMENCO MANAGER (none runs where this was written). Checked only with a
// stand-in `author` object: tests/core/test_flamenco_job.py. See docs/cluster.md, "Flamenco".
//
// Install: copy this file into the `scripts/` folder next to the flamenco-manager executable.
// Each task runs the extension's headless command through Flamenco's blender-render command:
//     {blender} {blenderargs} -c prt_bake FILE.blend [options] --output OUT_DIR/NAME.blend
// so the workers' Blender needs the PRT Baker extension installed. prt_bake writes through a
// temporary file renamed last: a failed bake writes nothing; Flamenco retries failed tasks and
// keeps each task's log.

const JOB_TYPE = {
  label: "PRT Bake (batch)",
  description: "Bake PRT transfer into many .blend files, one headless prt_bake per file",
  settings: [
    {
      key: "blendfiles", type: "string", required: true,
      description: "The .blend files to bake, separated by ';' (paths every worker can read)",
    },
    {
      key: "output_dir", type: "string", subtype: "dir_path", required: true,
      description: "Where the baked files are saved (one NAME.blend per input)",
    },
    {
      key: "options", type: "string", default: "--order 3 --samples 256",
      description: "prt_bake options for every file (not --output, --in-place or --render)",
    },
  ],
};

function stem(p) {
  const base = p.replace(/\\/g, "/").split("/").pop();
  return base.toLowerCase().endsWith(".blend") ? base.slice(0, -6) : base;
}

function compileJob(job) {
  const settings = job.settings;
  const files = settings.blendfiles.split(";").map((s) => s.trim()).filter((s) => s.length > 0);
  if (files.length == 0) {
    throw "no .blend files given";
  }
  const options = (settings.options || "").split(/\s+/).filter((s) => s.length > 0);
  for (const opt of options) {
    const name = opt.split("=")[0];
    if (name == "--output" || name == "--in-place" || name == "--render") {
      throw name + " is set by the job type (outputs go to output_dir)";
    }
  }
  const seen = {};
  for (const f of files) {
    const name = stem(f);
    if (seen[name]) {
      throw "two inputs named " + name + ".blend: " + seen[name] + " and " + f;
    }
    seen[name] = f;
    const out = settings.output_dir.replace(/[\\/]+$/, "") + "/" + name + ".blend";
    const task = author.Task("prt-bake-" + name, "blender");
    task.addCommand(author.Command("blender-render", {
      exe: "{blender}",
      exeArgs: "{blenderargs}",
      argsBefore: ["-c", "prt_bake"],
      blendfile: f,
      args: options.concat(["--output", out]),
    }));
    job.addTask(task);
  }
}
