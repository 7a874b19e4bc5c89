// Drives a Unity humanoid (Animator with a Humanoid avatar) from an axisbridge
// hub's calc/<actor> messages: global segment orientations Q and the hip
// position X (docs/protocol.md). Needs NetMQ and MessagePack-CSharp (README.md).
//
// Threads: a background thread owns the NetMQ SubscriberSocket, decodes each
// message and publishes the newest pose through one volatile reference; the
// main thread applies it in LateUpdate, after the Animator has written its own
// pose, so the mocap pose wins.
//
// Axes (SPEC.md sections 1-2, docs/vmc.md "Coordinates"):
//   calc Q: unit quaternion (s, x, y, z), Hamilton, active, in global BVH axes,
//           right-handed: X north, Y up, Z east. In the Axis Neuron T-pose every
//           Q is the identity, the body faces +Z and its left hand points +X.
//   calc X: metres, north-east-down (n, e, d), origin the hip at the first frame.
//   Unity:  left-handed, X right, Y up, Z forward; a humanoid in its T-pose faces
//           +Z with its left hand along -X.
// Both stand Y up facing +Z, so the change of axes is the mirror M = diag(-1, 1, 1):
//   a vector  v_unity = M v_bvh = (-x, y, z)
//   a rotation R_unity = M R M. A quaternion's vector part is an axial vector, so
//           it maps to det(M) M v = (x, -y, -z): (s, x, y, z) -> Unity
//           Quaternion(x: x, y: -y, z: -z, w: s). Unity's Quaternion * Vector3 is
//           the same formula as Hamilton's on the numbers, so this holds exactly.
//   hip X:  BVH vector (n, -d, e), so Unity (-n, -d, e) metres.
// The mirror keeps products, so global = parent * local keeps its meaning.
//
// Each bone gets  rotation = root.rotation * Q_unity * rest,  where rest is the
// bone's rotation relative to the avatar root captured at Start: the avatar
// must stand in its T-pose then (the Axis T-pose has Q = identity).

using System;
using System.Collections.Generic;
using System.Threading;
using MessagePack;
using NetMQ;
using NetMQ.Sockets;
using UnityEngine;

[RequireComponent(typeof(Animator))]
public class AxisbridgeHumanoid : MonoBehaviour
{
    [Tooltip("The hub's ZeroMQ PUB endpoint")]
    public string endpoint = "tcp://127.0.0.1:7100";

    [Tooltip("The actor to follow (the avatar name in Axis Neuron); empty: the first actor seen")]
    public string actor = "";

    [Tooltip("Move the hips by calc X (metres, relative to the first frame)")]
    public bool applyHipsPosition = true;

    [Tooltip("Scale of the hip motion, for an avatar of another size than the performer")]
    public float positionScale = 1f;

    // Axis Neuron calc bone -> Unity humanoid bone. Joints without a humanoid bone
    // (Spine1, the InHand joints) are not applied: with global orientations nothing
    // has to be folded, each mapped bone simply takes its own segment's Q.
    static readonly Dictionary<string, HumanBodyBones> BoneMap = BuildBoneMap();

    /// <summary>One decoded calc frame: per mapped bone its Unity rotation (root space), and the hip offset.</summary>
    sealed class Pose
    {
        public long Frame;
        public readonly Dictionary<HumanBodyBones, Quaternion> Rotations = new Dictionary<HumanBodyBones, Quaternion>();
        public Vector3 Hips; // Unity metres, root space, relative to the first frame
        public bool HasHips;
    }

    Animator animator;
    readonly Dictionary<HumanBodyBones, Transform> bones = new Dictionary<HumanBodyBones, Transform>();
    readonly Dictionary<HumanBodyBones, Quaternion> rest = new Dictionary<HumanBodyBones, Quaternion>();
    readonly List<HumanBodyBones> parentsFirst = new List<HumanBodyBones>(); // the avatar's bones, by depth in its hierarchy
    Vector3 restHips;
    bool hasUpperChest;

    Thread worker;
    volatile bool running;
    volatile Pose latest; // written by the worker, read by the main thread: a whole Pose is swapped at once

    void Start()
    {
        animator = GetComponent<Animator>();
        if (!animator.isHuman)
        {
            Debug.LogError("AxisbridgeHumanoid needs an Animator with a Humanoid avatar");
            enabled = false;
            return;
        }
        foreach (HumanBodyBones b in Enum.GetValues(typeof(HumanBodyBones)))
        {
            if (b == HumanBodyBones.LastBone) continue;
            Transform t = animator.GetBoneTransform(b);
            if (t == null) continue;
            bones[b] = t;
            rest[b] = Quaternion.Inverse(transform.rotation) * t.rotation; // T-pose rotation relative to the root
        }
        parentsFirst.AddRange(bones.Keys);
        parentsFirst.Sort((a, b) => Depth(bones[a]).CompareTo(Depth(bones[b])));
        hasUpperChest = bones.ContainsKey(HumanBodyBones.UpperChest);
        restHips = transform.InverseTransformPoint(bones[HumanBodyBones.Hips].position);

        AsyncIO.ForceDotNet.Force(); // NetMQ under Unity's Mono: use the managed socket implementation
        running = true;
        worker = new Thread(Receive) { IsBackground = true, Name = "axisbridge SUB" };
        worker.Start();
    }

    void LateUpdate()
    {
        Pose pose = latest;
        if (pose == null) return; // applied every frame, new or not: the Animator rewrites the bones each frame
        foreach (HumanBodyBones b in parentsFirst) // a parent's new rotation would move a child already set
        {
            if (pose.Rotations.TryGetValue(b, out Quaternion q))
                bones[b].rotation = transform.rotation * q * rest[b];
        }
        if (applyHipsPosition && pose.HasHips)
            bones[HumanBodyBones.Hips].position = transform.TransformPoint(restHips + positionScale * pose.Hips);
    }

    void OnDestroy()
    {
        running = false;
        if (worker != null && !worker.Join(1000)) Debug.LogWarning("axisbridge: the receive thread did not stop within 1 s");
        NetMQConfig.Cleanup(false);
    }

    static int Depth(Transform t)
    {
        int depth = 0;
        for (; t.parent != null; t = t.parent) depth++;
        return depth;
    }

    // ------------------------------------------------------------ worker thread

    void Receive()
    {
        var calcBones = new Dictionary<string, string[]>(); // actor -> calc bone order, from skeleton/<actor>
        string follow = string.IsNullOrEmpty(actor) ? null : actor;
        long skipped = 0;
        using (var sub = new SubscriberSocket())
        {
            sub.Options.ReceiveHighWatermark = 1000;
            sub.Connect(endpoint);
            sub.Subscribe("skeleton/" + (follow ?? ""));
            sub.Subscribe("calc/" + (follow ?? ""));
            List<byte[]> frames = null;
            while (running)
            {
                if (!sub.TryReceiveMultipartBytes(TimeSpan.FromMilliseconds(100), ref frames, 2)) continue;
                if (frames.Count != 2) continue;
                try
                {
                    string topic = System.Text.Encoding.UTF8.GetString(frames[0]);
                    var msg = MessagePackSerializer.Deserialize<Dictionary<string, object>>(frames[1]);
                    string who = (string)msg["actor"];
                    if (topic.StartsWith("skeleton/"))
                    {
                        calcBones[who] = Array.ConvertAll((object[])msg["calc_bones"], o => (string)o);
                    }
                    else if (calcBones.TryGetValue(who, out string[] names) && (follow == null || follow == who))
                    {
                        follow = who; // the first actor seen, from now on
                        latest = Decode(msg, names);
                    }
                }
                catch (Exception e) when (e is InvalidCastException || e is KeyNotFoundException || e is MessagePackSerializationException || e is ArgumentException)
                {
                    if (skipped++ % 1000 == 0) Debug.LogWarning($"axisbridge: skipped a message that does not decode ({skipped} so far): {e.Message}");
                }
            }
        }
    }

    /// <summary>A calc/ payload: bones n, Q (n x 4 float32: s, x, y, z), X (n x 3 float32: n, e, d metres).</summary>
    Pose Decode(Dictionary<string, object> msg, string[] names)
    {
        int n = Convert.ToInt32(msg["bones"]);
        if (names.Length != n) throw new ArgumentException($"calc has {n} bones, its skeleton names {names.Length}");
        float[] q = Floats((byte[])msg["Q"], n * 4);
        float[] x = Floats((byte[])msg["X"], n * 3);
        var pose = new Pose { Frame = Convert.ToInt64(msg["frame"]) };
        for (int i = 0; i < n; i++)
        {
            if (!BoneMap.TryGetValue(names[i], out HumanBodyBones b)) continue;
            if (names[i] == "Spine3" && !hasUpperChest) b = HumanBodyBones.Chest; // the top spine segment carries neck and shoulders
            else if (names[i] == "Spine2" && !hasUpperChest) continue;
            pose.Rotations[b] = UnityRotation(q, 4 * i);
            if (names[i] == "Hips")
            {
                pose.Hips = UnityPosition(x, 3 * i);
                pose.HasHips = true;
            }
        }
        return pose;
    }

    /// <summary>calc Q (s, x, y, z; BVH axes) at q[k..k+3] as a Unity rotation: Quaternion(x, -y, -z, s).</summary>
    static Quaternion UnityRotation(float[] q, int k) => new Quaternion(q[k + 1], -q[k + 2], -q[k + 3], q[k]);

    /// <summary>calc X (n, e, d metres) at x[k..k+2] as a Unity vector: BVH (n, -d, e), mirrored to (-n, -d, e).</summary>
    static Vector3 UnityPosition(float[] x, int k) => new Vector3(-x[k], -x[k + 2], x[k + 1]);

    /// <summary>The little-endian float32 values of a msgpack bin, copied (a bin has no alignment).</summary>
    static float[] Floats(byte[] bin, int count)
    {
        if (bin.Length != 4 * count) throw new ArgumentException($"expected {count} float32, got {bin.Length} bytes");
        if (!BitConverter.IsLittleEndian) throw new ArgumentException("this example reads float32 on little-endian machines only");
        var out_ = new float[count];
        Buffer.BlockCopy(bin, 0, out_, 0, bin.Length);
        return out_;
    }

    static Dictionary<string, HumanBodyBones> BuildBoneMap()
    {
        var m = new Dictionary<string, HumanBodyBones>
        {
            ["Hips"] = HumanBodyBones.Hips,
            ["Spine"] = HumanBodyBones.Spine,
            ["Spine2"] = HumanBodyBones.Chest,
            ["Spine3"] = HumanBodyBones.UpperChest,
            ["Neck"] = HumanBodyBones.Neck,
            ["Head"] = HumanBodyBones.Head,
        };
        foreach (string side in new[] { "Left", "Right" })
        {
            void Add(string axis, string unity) => m[side + axis] = (HumanBodyBones)Enum.Parse(typeof(HumanBodyBones), side + unity);
            Add("Shoulder", "Shoulder");
            Add("Arm", "UpperArm");
            Add("ForeArm", "LowerArm");
            Add("Hand", "Hand");
            Add("UpLeg", "UpperLeg");
            Add("Leg", "LowerLeg");
            Add("Foot", "Foot");
            string[] parts = { "Proximal", "Intermediate", "Distal" };
            foreach (var (axis, unity) in new[] { ("Thumb", "Thumb"), ("Index", "Index"), ("Middle", "Middle"), ("Ring", "Ring"), ("Pinky", "Little") })
                for (int k = 0; k < 3; k++) Add($"Hand{axis}{k + 1}", unity + parts[k]);
        }
        return m;
    }
}
