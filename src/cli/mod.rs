//! Subcommands of the `streetcross` binary.

mod args;
mod bench;
mod classify;
mod compare;
mod decide;
mod demo;
mod error;
mod eval;
mod eval_crossing;
mod eval_lights;
mod export_crossing;
mod export_windows;
mod inspect;
mod plot;
mod plot_lights;
mod run;

use std::process::ExitCode;

use args::Args;
use error::{CliError, Result};
use streetcross::Isa;

const USAGE: &str = "\
streetcross: CPU inference for autonomous street crossing (IA-TCNN, AtteNet, ARCP)

Usage: streetcross <command> [options]

Commands:
  demo      the robot at a shipped simulated crossing, tick by tick, and a picture of it
  run       run a network on named tensors from a safetensors file
  classify  traffic-light state of camera images (AtteNet)
  decide    replay a track file (and camera frames) through ARCP, one decision per tick
  predict   predicted trajectories of every tracked agent (IA-TCNN), as CSV or JSON
  eval-trajectories  ADE/FDE, best-of-20, NLL, calibration on ETH/UCY, L-CAS, DUT, TrajNet++
  eval-lights        traffic-light accuracy, red read as green, PR curves, robustness (AtteNet)
  eval-crossing      score a crossing method against ground-truth labels
  export-crossing    the labelled ticks of a simulated or DUT split as tensors for training
  export-windows     the ETH/UCY, L-CAS, DUT or simulated windows of one split as tensors for training
  plot-trajectories  draw one window's observed, true and predicted trajectories to a PNG
  inspect   show a weight file's config, tensors and size
  bench     time the engine's forward pass (median and p90)
  compare   compare two tensor files within the golden tolerance
  help      show help for a command

Environment:
  STREETCROSS_ISA=scalar|avx2|avx512   force a kernel path (default: the best this CPU has)

Run 'streetcross help <command>' for the options of a command.";

const DEMO_HELP: &str = "\
Usage: streetcross demo [options]

Plays one simulated episode as the robot loop runs it: every tracker frame
into the streaming window, and at every decision tick the light's photo and
the window through the crossing predictor (ARCP(TLR+MP), with ARCP(MP) where
the crossing has no light). Prints per tick the true light, what AtteNet saw,
P(cross), the decision and its reason, the truth (the labelling rule on the
simulator's ground truth) and the milliseconds per stage, then a summary;
writes a PNG of the scene at one tick above the decision timeline.

Options:
  --data D           simulated data set (default data/scenarios, the shipped test split)
  --episode ID       episode id (default test-00-e0)
  --weights W        crossing model (default weights/crossing/arcp.safetensors)
  --motion-only M    model for ticks without a light photo (default
                     weights/crossing/arcp_mp.safetensors when W reads images)
  --no-motion-only   no fallback: a tick without a photo is refused (Don't cross)
  --out P.png        the picture (default out/demo.png)
  --at T             the scene picture's time, seconds (default: the first Cross)
  --quiet            the summary only
  --allow-untrained  let an untrained model decide (it is refused otherwise)
  --threads N        threads to run on (default: all cores)";

const RUN_HELP: &str = "\
Usage: streetcross run --weights W --input X --output Y [options]

Runs the network in weight file W on the named f32 tensors of X (batch first)
and writes its outputs to Y, both safetensors (tensors and shapes:
docs/contract.md#the-run-command):
  ia_tcnn  in:  window [B, N_max, T_obs, F], mask [B, N_max, T_obs]
           out: mean, sigma [B, N_max, T_pred, 2|3], rho, p_valid [B, N_max, T_pred],
                quat [B, N_max, T_pred, 2] (pose profile)
  attenet  in:  image [B, size, size, 3] (NHWC, already normalised)
           out: logits, probs [B, C], features [B, h, w, c] (the F5 map)
  arcp     in:  window, mask and/or image, as its modalities need
           out: p_cross [B], logits, probs [B, 2] (Cross, Don't cross),
                and the streams' outputs as tcnn.* and attenet.*
Tensors of X the network does not read are ignored (so a golden IO file works as X).

Options:
  --weights W      weight file (safetensors with config metadata)
  --input X        input tensors
  --output Y       where to write the outputs
  --threads N      threads to run on (default: all cores)
  --isa NAME       kernel path: scalar, avx2, avx512 (default: the best this CPU has)
  --check REF      compare every output with the same-named tensor of REF and fail
                   if any is outside the tolerance |got-want| <= tol*max(1,|want|)
  --tol T          tolerance for --check (default 1e-4)";

const INSPECT_HELP: &str = "\
Usage: streetcross inspect W [--json] [--calibrate [--threads T] [--batch B] [--agents A] [--isa NAME]]

Prints the config, every tensor (name, dtype, shape), the parameter count and
the file size of weight file W, the multiply-adds per input (for IA-TCNN
also those a dense causal conv would need) and the algorithm each conv layer
runs (IA-TCNN's causal convs: direct or Toom-Cook; AtteNet's 3x3: direct or
Winograd), as the cost rule picks it at load.
  --json       print one JSON object instead
  --calibrate  time every candidate algorithm of each of those layers on this CPU
               (T threads, default every core; B windows or images a call, default
               1; an agent-frame IA-TCNN runs A sequences a window, default half
               its slots) and print each layer's times, the rule's pick and the
               fastest (`bench --calibrate` runs with the latter)";

const CLASSIFY_HELP: &str = "\
Usage: streetcross classify --weights W IMAGE... [--roi X,Y,W,H] [--json] [--threads N] [--isa NAME]

Reads each JPEG or PNG (any size; RGB, RGBA or gray), brings it to the network's
input as the AtteNet config W says (fit \"crop\": shorter side resized, centre
crop; fit \"pad\": padded to a square with the mean colour, resized), normalises
it, and prints the traffic-light state with every class probability. An image
that cannot be read is reported and the others still run; the exit code is then 1.
  --roi X,Y,W,H  classify only that region of each image, in pixels: first column X,
                 first row Y, width W, height H (an image it does not fit in is an error)
  --json   print one JSON document: {\"weights\", \"classes\"[, \"roi\"], \"results\": [{\"image\", \"state\", \"probs\"} | {\"image\", \"error\"}]}";

const DECIDE_HELP: &str = "\
Usage: streetcross decide --weights W --tracks T [--image I | --frames DIR] [options]

Replays the tracks T tick by tick through the ARCP model W: every distinct
timestamp is one frame pushed into the streaming window, then one decision.
Decisions are fail-safe: any problem gives DON'T CROSS with the reason.
  --tracks T         .csv with header t,track_id,class,x,y,v,yaw (v, yaw may be empty),
                     or an ETH/UCY Social-GAN text file (frame ped x y; 25 frames/s);
                     - reads standard input (CSV when it starts with the header)
  --image I          one camera image (JPEG/PNG) used at every tick
  --frames DIR       camera frames named by timestamp in seconds (12.4.jpg); each tick
                     uses the newest frame at or before it, if at most 1 s old
  --motion-only W2   an ARCP(MP) model that decides while there is no camera image
  --allow-untrained  let a model whose trained_on says it is untrained decide (else
                     every tick is DON'T CROSS; UNTRAINED is printed on stderr either way)
  --json             one JSON object per tick (JSON Lines)
  --threads N        threads to run on (default: all cores)";

const PREDICT_HELP: &str = "\
Usage: streetcross predict --weights W --tracks T [--at SECONDS] [--json] [options]

Predicts every agent's trajectory with the IA-TCNN model W from the last T_obs
frames of the tracks T at or before --at (default: the last frame). Prints CSV
track_id,step,t,x,y[,v],sigma_x,sigma_y,rho,p_valid, or with --json one document.
Agents that do not fit in N_max slots are listed on stderr (in the JSON too).
  --threads N, --isa NAME   as for run";

const EVAL_HELP: &str = "\
Usage: streetcross eval-trajectories --scene S (--model M | --weights W [--model VARIANT]) [options]
       streetcross eval-trajectories --dataset lcas|dut [--split test|val] (--weights W | --model B) [options]
       streetcross eval-trajectories --dataset trajnetpp --data FILE.ndjson (--weights W | --model B) [options]

Evaluates IA-TCNN models, or a baseline of record, on the ETH/UCY test scene S
under the Social-GAN protocol: every run of 20 consecutive frames (8 observed,
12 predicted, 2.5 fps) with at least 2 pedestrians in all 20; every pedestrian
seen in the 8 observed frames feeds the input, those in all 20 are scored.
Prints scene, model, windows, agents, ADE, FDE (metres), ADE_sq (the paper's
squared-error variant, mean squared distance in m^2), and for models that
predict a distribution minADE20 / minFDE20 (best of 20 sampled trajectories),
NLL (nats, mean over agents and steps), cal1s% / cal2s% (true positions within
Mahalanobis distance 1 / 2; a calibrated Gaussian gives 39.3 / 86.5), '-' where
a model has none; fit is the baseline's parameter (k=, a=). With --scene all,
the five scenes and an average row (mean of the five; windows and agents summed).
Scored agents that do not fit into N_max slots are reported on stderr and left out.
Every model works in annotated-frame steps: a file's frame step is its most common
difference between consecutive distinct frame ids (or --frame-step), one step =
0.4 s, so ids stepping by 5 or by 20 give the same windows and figures.

Baselines B (--model): cv (last displacement), cv-k (velocity over the last k
displacements, k in 1..7 with the lowest ADE on the training split), cv-gauss (CV
means, isotropic sigma a * step, a fitted on the training split by maximum
likelihood), cv-s (Schoeller et al. 2020: 20 samples turn the CV velocity by
N(0, 25 deg); its ADE/FDE are CV's). The fitted k or a is printed on stderr and in
the fit column. Training split: <scene>/train/ of the Social-GAN layout (ETH/UCY),
the train split (lcas, dut); a TrajNet++ file has none (see --fit-on-eval).

With --dataset lcas (xy, 2.5 fps, 8 observed / 12 predicted, one window per
TrajNet++ scene, scenes split 70/10/20 in time order) or --dataset dut (pose:
pedestrians and cars, one sample every 12 video frames = 2 fps, 10 observed /
10 predicted = 5 s / 5 s, split by clip number mod 5: 0 test, 2 val), prints
the same and for dut also the heading error (degrees) and speed error (m/s).
The baselines of dut hold the last observed speed and heading.
With --dataset trajnetpp, any TrajNet++ file: one window per scene, its last
t_obs + t_pred frames (each scene's fps and frame step), xy profile; the primary
pedestrian and every other agent present in all window frames are scored.
  --dataset D    eth_ucy (default), lcas, dut or trajnetpp
  --scene S      eth, hotel, univ, zara1, zara2 or all (eth_ucy only)
  --split S      test (default) or val (lcas, dut)
  --model M      cv, cv-k, cv-gauss, cv-s (the baselines), or ia_tcnn, ia_linconv or
                 ia_drestcnn (eth_ucy): each scene's own leave-one-out model
                 <folder>/<scene>/<M>.safetensors, the folder being --weights or
                 by default the shipped weights/eth_ucy
  --weights W    IA-TCNN weights (xy profile for eth_ucy/lcas/trajnetpp, pose for dut);
                 for eth_ucy also a folder of per-scene models as above
  --data DIR     eth_ucy: folder with <scene>/test/ files (default: data/eth_ucy, shipped);
                 lcas/dut: folder with lcas/trajnetpp/lcas.ndjson and
                 dut/trajectories_filtered/ (default: ../shared/data; not shipped);
                 trajnetpp: the .ndjson file (required)
  --train-data DIR  eth_ucy: folder with <scene>/train/ for fitting cv-k / cv-gauss
                 (default: --data if it has them, else ../shared/data/eth_ucy)
  --cv-k K       cv-k's k (1..7) instead of fitting it
  --cv-sigma-a A cv-gauss's a (metres per step) instead of fitting it
  --fit-on-eval  trajnetpp: fit cv-k / cv-gauss on the evaluated file itself (optimistic;
                 without it cv-k uses k = 1 and cv-gauss needs --cv-sigma-a)
  --sigma-floor F  IA-TCNN: uncertainty floor in metres per step in place of the model
                 files' sigma_floor (step k's covariance + (F (k+1))^2 I)
  --frame-step N eth_ucy, trajnetpp: frame ids per annotated frame, for every file or
                 scene (default: taken from the data)
  --t-obs N, --t-pred N   trajnetpp: observed / predicted frames (default 8 / 12)
  --json         one JSON object per scene: {\"scene\", \"model\", \"windows\", \"agents\",
                 \"ade\", \"fde\", \"ade_sq\", \"min_ade_20\", \"min_fde_20\", \"nll\",
                 \"calib_1sigma\", \"calib_2sigma\" (shares 0..1), \"cv_k\", \"cv_sigma_a\",
                 \"fit_source\", \"frame_step\", \"unscored_dropped\"} (null where undefined);
                 for lcas/dut/trajnetpp \"dataset\", \"split\" instead of \"scene\" and no
                 \"ade_sq\"/\"frame_step\", for dut also \"heading_deg\", \"speed_mps\", for
                 trajnetpp also \"data\", \"fps\", \"frame_steps\", \"t_obs\", \"t_pred\"
  --threads N, --isa NAME   as for run";

const EVAL_LIGHTS_HELP: &str = "\
Usage: streetcross eval-lights [--model attenet|color-rule] [--weights W] [--data DIR]
                               [--split test|val|train] [--perturb NAME|all] [--json]
                               [--pr-curves P.png] [--confusion P.png] [--batch N] [options]

Classifies every photo of one split of the Udacity / MIT traffic-light photos
(<DIR>/{training,test}/{red,yellow,green}/*.jpg) and prints the accuracy, red
read as green (the error that sends the robot into traffic) on a line of its
own, per class the photos, predictions, precision, recall and average precision
(AP, one class against the rest), and the confusion matrix (rows the true
class, columns the predicted one). Data labels are matched to the model's
classes by name; a photo of a class the model lacks is always wrong. Splits:
test is the test folder; val is every fifth photo of each training class folder
(file names in byte order, indices 0, 5, 10, ...), train the rest of training.
  --model M      attenet (default): the engine's AtteNet, preprocessed as its config
                 says, --batch photos per forward pass; color-rule: the baseline of
                 record, HSV hue bands counted in their lamp's vertical third (red
                 top, yellow middle, green bottom), thresholds picked on train only
  --weights W    AtteNet weights, or an ARCP holding one (default
                 weights/attenet/lights.safetensors); untrained weights are flagged
  --data DIR     the photos (default ../shared/data/traffic_lights/udacity_mit; not shipped)
  --split S      test (default), val or train
  --perturb P    clean (default), blur (Gaussian, sigma 4 % of the shorter side), dark
                 (x0.5), bright (x1.5, clipped), jpeg30 (re-encoded at quality 30),
                 rotate10 (10 deg counter-clockwise about the centre), offcentre (the
                 crop shifted by 10 % of width and height, direction by photo index);
                 geometric ones fill with the nearest border pixel. all: every one, one
                 row each (clean first): the robustness table
  --pr-curves P  write the precision-recall curves to P (PNG; with --perturb all, of
                 the clean run)
  --confusion P  write the confusion matrix as a heat map with counts to P (PNG; idem)
  --batch N      photos per AtteNet forward pass (default 32; the workspace grows with
                 N, about 30 MB per photo at the default 224 x 224 input)
  --json         one JSON object per perturbation: {\"model\", \"weights\", \"trained_on\",
                 \"untrained\", \"data\", \"split\", \"perturbation\", \"photos\",
                 \"model_classes\", \"accuracy\", \"per_class\": [{\"class\", \"in_model\",
                 \"photos\", \"predicted\", \"precision\", \"recall\", \"average_precision\"}],
                 \"red_as_green\": {\"count\", \"red_photos\", \"share\"}, \"confusion\":
                 {\"classes\", \"counts\"}, \"pr_curves\": [{\"class\", \"average_precision\",
                 \"points\": [{\"threshold\", \"precision\", \"recall\"}]}], \"predictions\":
                 [{\"photo\", \"label\", \"predicted\", \"probs\"}]} (null where undefined)
  --threads N, --isa NAME   as for run";

const EVAL_CROSSING_HELP: &str = "\
Usage: streetcross eval-crossing --data D [--split test|val|train] --model M [options]
       streetcross eval-crossing --dataset dut [--split test|val|train] --model M [options]
       streetcross eval-crossing --tracks FILE --corridor x,y,heading_deg,length,width --model M [options]

Scores a crossing method against labels made from the ground truth
(docs/crossing_benchmark.md). A tick is safe iff the light (if any) is green or
off and, while the robot crosses at --speed from that tick (road width / speed
seconds), no vehicle or cyclist is inside the corridor grown by --margin and no
agent comes within --margin of the robot. A tick whose crossing would end after
the annotation has no label (counted, left out). Prints the safe class's
precision, recall and accuracy (the paper's table), the false-safe rate (unsafe
ticks called safe per 1,000 unsafe ticks) and the counts: TS/FS/TU/FU = true
safe, false safe, true unsafe, false unsafe; the label balance and every false
safe (tick, conflict, whether that agent was in view) go to stderr.

--dataset dut: the 17 DUT crosswalk clips, split by clip as eval-trajectories
(NN mod 5: 0 test, 2 val, else train); one sample every 12 video frames (2 fps,
the shipped DUT model's rate), a tick at every sample from the 10th, two robots
(west kerb x 9.33 heading east, east kerb x 17.35 heading west, on the crosswalk's
centre line y 11.61: found from the pedestrians' crossings and the cars' lane).
--tracks FILE: a track file as for decide (.csv t,track_id,class,x,y,v,yaw, or
Social-GAN text), one robot at --corridor; the file's distinct times are the
samples, a tick at every one from the T_obs-th.

--data D: a simulated data set (docs/crossing_benchmark.md, \"Simulated
intersections\"): one robot per episode at its corridor, a tick per row of
ticks.csv observing the tracker's last T_obs frames (tracks.csv), labelled by
this rule on truth.csv with the rule of D/dataset.json (ticks where the
simulator's label differs are listed on stderr); the photo and the true light
per tick.

Methods (--model):
  truth    the labels themselves through the same scoring path (must be 100%)
  cv-rule  constant-velocity positions over the model horizon (10 steps) fed to
           the same rule; beyond the horizon the last velocity is extrapolated
  ia_tcnn  IA-TCNN means (--weights W, default the shipped weights/dut model;
           with --data weights/crossing/ia_tcnn), optionally grown by k sigma
           (--sigma-k), fed to the same rule
  With --data, cv-rule and ia_tcnn read the light with AtteNet from the tick's
  photo (CV+TLR, docs/contract.md#baselines; --attenet W, default
  weights/attenet/lights.safetensors; no photo: no light) or take the true one
  (--light truth).
  arcp     (--data, --dataset dut) ARCP as the robot runs it (--weights W, any
           modalities: TLR+MP, TLR, MP; on DUT an MP file such as
           weights/dut/arcp_mp.safetensors): each tick through
           CrossingPredictor::decide with its photo and window; Cross = safe.
           --motion-only W2 decides the ticks without a photo (--data); a
           fail-safe refusal is unsafe, counted by reason; --allow-untrained
           lets untrained weights decide (tests only)
  ncp      (--data) NCP(TLR+MP), --weights W
  forest   (--data, --dataset dut) the Random Forest, --weights W (on DUT
           weights/dut/forest.safetensors: no light classes; its window is the
           shipped DUT model's layout)
  On DUT, arcp and forest see every tick in its robot's frame (origin at the
  robot's kerb point, x across the road), as export-crossing --dataset dut
  writes it; the labels are the world-frame rule's (the same in either frame).
Options:
  --speed M_S      robot crossing speed (default 1.25 m/s, the DUT crossers' median)
  --margin M       safety margin (default 1.5 m)
  --pedestrian-margin M|none  the robot check's margin for pedestrians (default: --margin);
                   none: pedestrians are never a conflict (DUT's crowds fill the crosswalk)
  --width W        dut: corridor width (default 2 m)
  --light L        tracks: the light at every tick, green|red|yellow|off (default none)
  --sigma-k K|fit  grow each predicted position's clearance by K * max(sigma_x,
                   sigma_y) (default 0); fit: choose K on dut val by accuracy
  --data DIR       with --dataset dut: folder with dut/trajectories_filtered/
                   (default ../shared/data); alone: the simulated data set
  --by-kind        --data: also the scores per kind of crossing
  --json           one JSON object: benchmark, method, speed, margin, dt, t_obs,
                   sigma_k, ticks, labelled, safe, unsafe, unlabelled, true_safe,
                   false_safe, true_unsafe, false_unsafe, precision, recall,
                   accuracy, false_safe_per_1000 (null where undefined), dropped_agents,
                   false_safe_ticks [{key, conflict, observed}]; with --data also
                   data, light, refused, refusals [{reason, ticks, first}] and
                   (--by-kind) by_kind [{kind, labelled, true_safe, ...}]; arcp
                   and forest on DUT also frame (robot), refused, refusals
  --confusion P.png  draw the confusion matrix (labels across, calls down)
  --threads N, --isa NAME   as for run";

const EXPORT_CROSSING_HELP: &str = "\
Usage: streetcross export-crossing --data D --split train|val|test --out F.safetensors
                                   [--tcnn W] [--attenet W]
       streetcross export-crossing --dataset dut --split train|val|test --out F.safetensors
                                   [--tcnn W] [--pedestrian-margin M|none] [--data DIR]

Writes every labelled tick of a simulated split, or of a DUT split (labels by the
engine's rule; on DUT the default rule or --pedestrian-margin, recorded in the
metadata's rule; every tick moved into its robot's frame: origin at the robot's
kerb point, x across the road; window layout of --tcnn, default
weights/dut/ia_tcnn.safetensors; no photo, no light) as f32 tensors for a
crossing trainer, B ticks:
  window [B, N_max, T_obs, F], mask [B, N_max, T_obs]: what IA-TCNN receives
    inside decide, before its own normalisation (layout of --tcnn, default
    weights/crossing/ia_tcnn.safetensors);
  image [B, S, S, 3]: the tick's photo through the AtteNet preprocessing of
    --attenet (default weights/attenet/lights.safetensors), zeros without one;
  has_image [B], label [B] (1 safe, 0 unsafe), light [B] (0 red, 1 green,
  2 yellow, 3 none), kind [B] (-1 on DUT), t [B], episode [B], slots_dropped [B],
  light_probs [B, L] (L 0 on DUT), features [B, F] (the forest's);
and the configs, the kind and episode lists and the command in __metadata__.
The same command writes the same bytes.";

const EXPORT_WINDOWS_HELP: &str = "\
Usage: streetcross export-windows --dataset eth_ucy --scene eth|hotel|univ|zara1|zara2
                                  --split train|val|test --out F.safetensors
                                  [--n-max N] [--data DIR] [--min-scored K]
       streetcross export-windows --dataset lcas|dut --split train|val|test --out F.safetensors
                                  [--n-max N] [--data DIR]
       streetcross export-windows --dataset scenarios --data D --split train|val|test --out F
                                  [--n-max N]

Writes the windows of one split, exactly as eval-trajectories builds them, as f32
tensors (W windows, slots in the order of docs/contract.md#window,
caller's frame, not normalised):
  window [W, N_max, T_obs, F], mask [W, N_max, T_obs],
  future [W, N_max, T_pred, F] (true features at the predicted steps),
  future_mask [W, N_max, T_pred], scored [W, N_max] (0/1),
and the protocol (fps, dt, t_obs, t_pred, profile, split and feature rules,
window keys, dropped agents) in __metadata__. Agents beyond N_max are reported.
  --n-max N      agent slots (default 80 for eth_ucy, 64 for lcas, 96 for dut,
                 80 for scenarios)
  --data DIR     as for eval-trajectories (default: ../shared/data); eth_ucy: the
                 folder holding <scene>/{train,val,test}/ (default:
                 ../shared/data/eth_ucy, else the shipped data/eth_ucy, test only);
                 scenarios: the simulated data set D. Its windows are the episodes'
                 tracker frames (tracks.csv, what the robot sees: noisy), xy, T_obs 8,
                 T_pred 12, 2.5 fps, every run of 20 frames, stride 1
eth_ucy: the Social-GAN windows of <scene>/<split>/ (every run of 20 distinct
frames of a file, stride 1; xy, T_obs 8, T_pred 12, 2.5 fps; the scene, files and
frame steps in __metadata__). --split has no default: the test files are read
only when --split test is given.
  --min-scored K fewest agents present in all 20 frames of a kept window (default
                 2, the evaluation protocol); 0 keeps every window (each has an
                 observed agent; what a trainer learns from)";

const PLOT_HELP: &str = "\
Usage: streetcross plot-trajectories (--weights W | --model cv)
                                     (--scene S [--window I] | --tracks T [--at SECONDS])
                                     --out FILE.png [options]

Draws one window to a 1200x900 PNG: every agent's observed path (8 frames), the
ground-truth future of the scored agents (12 frames), every predicted agent's
mean trajectory and 1-sigma ellipses of its bivariate Gaussian (sigma_x, sigma_y,
rho) at every third predicted step and the last; axes in metres at equal scale,
legend beside the chart, title naming the scene (or track file), window and model.
  --scene S      eth, hotel, univ, zara1 or zara2: an ETH/UCY test window under the
                 Social-GAN protocol, as eval-trajectories scores it
  --window I     index of the window among the scene's windows (0-based; default:
                 the one with the most scored agents, the earliest of ties; the
                 chosen index is printed on stderr)
  --tracks T     a track file as for predict (CSV or Social-GAN text): the prediction
                 from the last T_obs frames at or before --at (default: the last
                 frame), without ground truth
  --weights W    IA-TCNN weights (xy profile)
  --model cv     the constant-velocity baseline instead
  --with-cv      also draw the constant-velocity means (orange, dotted), to compare
  --out FILE     the PNG to write
  --data DIR     folder with <scene>/test/ files (default: data/eth_ucy, shipped)
  --threads N, --isa NAME   as for run";

const BENCH_HELP: &str = "\
Usage: streetcross bench --network ia_tcnn|attenet|arcp (--weights W | --config C.json)
                         [--batch B] [--valid N] [--preprocess WxH] [--threads T] [--iters N] [--warmup K]
                         [--isa NAME] [--calibrate] [--json]

Times N forward passes (after K warm-up calls) on random inputs of the right
shape with the workspace reused, and prints the median and p90 in ms. With
--config the weights are seeded random ones for that config (latency does not
depend on values). IA-TCNN windows have every slot observed in every frame.
  --valid N  only the first N slots of each IA-TCNN window hold an agent, the
             others are empty (an agent-frame IA-TCNN runs one sequence per agent)
  --preprocess WxH  AtteNet: each call first preprocesses a random W x H camera image per
             batch element as the config says (its fit), then runs the network
  --calibrate  choose each conv layer's algorithm by timing every candidate at
             these threads and this batch on this CPU (see `inspect --calibrate`)
             instead of by the cost rule
  --json     one object: {\"network\", \"batch\", \"threads\", \"isa\", \"iters\", \"median_ms\", \"p90_ms\",
             \"conv_algorithms\"[, \"valid_slots\"][, \"preprocess\"]}";

const COMPARE_HELP: &str = "\
Usage: streetcross compare GOT WANT [--tol T]

Compares every tensor of WANT with the same-named tensor of GOT: shape, the
largest absolute difference, and whether |got-want| <= T*max(1,|want|) holds
(default T = 1e-4, the fp32 golden tolerance of
docs/contract.md#golden-files-and-tolerance). Exits 1 if any tensor fails
or is missing.";

/// Entry point: parse, dispatch, print errors, pick the exit code.
pub fn main() -> ExitCode {
    quiet_on_closed_stdout();
    let raw: Vec<String> = std::env::args().skip(1).collect();
    match dispatch(&raw) {
        Ok(()) => ExitCode::SUCCESS,
        Err(CliError::Usage(msg)) => {
            eprintln!("error: {msg}\n\nRun 'streetcross help' for usage.");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `streetcross decide ... | head` closes stdout early: end quietly like
/// other command-line tools instead of printing a panic for `println!`.
fn quiet_on_closed_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let text = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if text.contains("failed printing to stdout") && text.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn dispatch(raw: &[String]) -> Result<()> {
    let Some((command, rest)) = raw.split_first() else {
        return Err(CliError::Usage(format!("no command given\n\n{USAGE}")));
    };
    let wants_help = rest.iter().any(|a| a == "--help" || a == "-h");
    let help_for = |cmd: &str| -> Option<&'static str> {
        match cmd {
            "demo" => Some(DEMO_HELP),
            "run" => Some(RUN_HELP),
            "inspect" => Some(INSPECT_HELP),
            "compare" => Some(COMPARE_HELP),
            "bench" => Some(BENCH_HELP),
            "classify" => Some(CLASSIFY_HELP),
            "decide" => Some(DECIDE_HELP),
            "predict" => Some(PREDICT_HELP),
            "eval-trajectories" => Some(EVAL_HELP),
            "eval-lights" => Some(EVAL_LIGHTS_HELP),
            "eval-crossing" => Some(EVAL_CROSSING_HELP),
            "export-crossing" => Some(EXPORT_CROSSING_HELP),
            "export-windows" => Some(EXPORT_WINDOWS_HELP),
            "plot-trajectories" => Some(PLOT_HELP),
            _ => None,
        }
    };
    if let Some(text) = help_for(command).filter(|_| wants_help) {
        println!("{text}");
        return Ok(());
    }
    match command.as_str() {
        "demo" => demo::demo(Args::parse(
            rest,
            &["quiet", "allow-untrained", "no-motion-only"],
        )?),
        "run" => run::run(Args::parse(rest, &[])?),
        "inspect" => inspect::inspect(Args::parse(rest, &["json", "calibrate"])?),
        "compare" => compare::compare(Args::parse(rest, &[])?),
        "bench" => bench::bench(Args::parse(rest, &["json", "calibrate"])?),
        "classify" => classify::classify(Args::parse(rest, &["json"])?),
        "decide" => decide::decide(Args::parse(rest, &["json", "allow-untrained"])?),
        "predict" => decide::predict(Args::parse(rest, &["json"])?),
        "eval-trajectories" => {
            eval::eval_trajectories(Args::parse(rest, &["json", "fit-on-eval"])?)
        }
        "eval-lights" => eval_lights::eval_lights(Args::parse(rest, &["json"])?),
        "eval-crossing" => eval_crossing::eval_crossing(Args::parse(
            rest,
            &["json", "by-kind", "allow-untrained"],
        )?),
        "export-crossing" => {
            let command = std::iter::once("streetcross".to_owned())
                .chain(std::iter::once(command.clone()))
                .chain(rest.iter().cloned())
                .collect::<Vec<_>>()
                .join(" ");
            export_crossing::export_crossing_cmd(Args::parse(rest, &[])?, &command)
        }
        "export-windows" => export_windows::export_windows(Args::parse(rest, &[])?),
        "plot-trajectories" => plot::plot_trajectories(Args::parse(rest, &["with-cv"])?),
        "help" | "--help" | "-h" => match rest.first() {
            None => {
                println!("{USAGE}");
                Ok(())
            }
            Some(cmd) => match help_for(cmd) {
                Some(text) => {
                    println!("{text}");
                    Ok(())
                }
                None => Err(CliError::Usage(format!(
                    "no help for {cmd:?}: not a command\n\n{USAGE}"
                ))),
            },
        },
        "--version" | "-V" => {
            println!("streetcross {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        other => Err(CliError::Usage(format!("unknown command {other:?}"))),
    }
}

/// The kernel path from `--isa`, else `STREETCROSS_ISA`, else the best.
fn isa_option(args: &mut Args) -> Result<Isa> {
    Ok(match args.opt("isa") {
        Some(name) => Isa::from_name(&name)?.require()?,
        None => Isa::selected()?,
    })
}

/// `--threads`, defaulting to every core.
fn threads_option(args: &mut Args) -> Result<usize> {
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    let n = args.parsed("threads", all)?;
    if n == 0 {
        return Err(CliError::Usage("--threads must be at least 1".into()));
    }
    Ok(n)
}

/// Creates the folders above `path` that are missing, so an output may name
/// a new folder.
fn create_parent_dir(path: &std::path::Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| streetcross::Error::io(dir, e))?;
    }
    Ok(())
}

/// Runs `evaluate` with a `{label}: done/total {unit}` line on stderr when it
/// is a terminal, cleared afterwards.
fn with_progress<R>(
    label: &str,
    unit: &str,
    evaluate: impl FnOnce(&dyn Fn(usize, usize)) -> streetcross::Result<R>,
) -> Result<R> {
    use std::io::{IsTerminal, Write};
    let show = std::io::stderr().is_terminal();
    let progress = |done: usize, total: usize| {
        if show {
            eprint!("\r{label}: {done}/{total} {unit}");
            let _ = std::io::stderr().flush();
        }
    };
    let result = evaluate(&progress);
    if show {
        eprint!("\r\x1b[K");
    }
    Ok(result?)
}
