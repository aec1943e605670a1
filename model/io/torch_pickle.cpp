#include "io/torch_pickle.h"

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <memory>

#include "common/error.h"

namespace voxeld {

namespace {

constexpr int kMaxDepth = 64;                  // of tuples in tuples, and of open marks
constexpr size_t kMaxStack = 1u << 20;         // values on the stack at once
constexpr size_t kMaxMemo = 1u << 20;          // memo entries
constexpr uint64_t kMaxElements = 1ull << 40;  // in one storage or tensor: past any real checkpoint
constexpr size_t kMaxDims = 16;

// The element size of each storage type LibTorch names in a persistent id.
int storage_item_bytes(const std::string& global) {
  static const std::map<std::string, int> kTypes = {
      {"torch FloatStorage", 4},    {"torch DoubleStorage", 8},       {"torch HalfStorage", 2},
      {"torch BFloat16Storage", 2}, {"torch LongStorage", 8},         {"torch IntStorage", 4},
      {"torch ShortStorage", 2},    {"torch CharStorage", 1},         {"torch ByteStorage", 1},
      {"torch BoolStorage", 1},     {"torch ComplexFloatStorage", 8}, {"torch ComplexDoubleStorage", 16}};
  const auto it = kTypes.find(global);
  return it == kTypes.end() ? 0 : it->second;
}

struct Value;
using Ref = std::shared_ptr<const Value>;

// What the machine keeps of a value: containers hold no items (nothing later needs them, and so no value can come
// to hold itself), tuples do.
struct Value {
  enum class Kind { None, Bool, Int, Float, String, Tuple, List, Dict, Global, Storage, Tensor, Object };
  Kind kind = Kind::None;
  int64_t number = 0;      // Int, Bool; a Storage's element count; a Tensor's index
  std::string text;        // String, Global ("module name"), a Storage's key
  int item_bytes = 0;      // of a Storage
  std::vector<Ref> items;  // of a Tuple
  int depth = 0;
};

Ref make(Value::Kind kind, int64_t number = 0, std::string text = "") {
  auto v = std::make_shared<Value>();
  v->kind = kind;
  v->number = number;
  v->text = std::move(text);
  return v;
}

class Machine {
 public:
  Machine(std::string_view pickle, const std::string& what, const std::function<int64_t(const std::string&)>& bytes)
      : in_(pickle), what_(what), record_bytes_(bytes) {}

  std::vector<TensorDeclaration> run() {
    while (true) {
      const unsigned char op = static_cast<unsigned char>(*take(1));
      if (op == '.') return std::move(tensors_);
      step(op);
    }
  }

 private:
  [[noreturn]] void fail(const std::string& why) const {
    throw invalid_input(what_ + ": " + why + " (at byte " + std::to_string(at_) + ")");
  }
  const char* take(size_t n) {
    if (n > in_.size() - at_) fail("the pickle ends before its STOP");
    const char* p = in_.data() + at_;
    at_ += n;
    return p;
  }
  uint64_t little(size_t n) {
    const char* p = take(n);
    uint64_t v = 0;
    for (size_t i = n; i-- > 0;) v = (v << 8) | static_cast<unsigned char>(p[i]);
    return v;
  }
  std::string line() {
    const size_t end = in_.find('\n', at_);
    if (end == std::string_view::npos || end - at_ > 256) fail("a GLOBAL's name does not end within 256 bytes");
    std::string s(in_.substr(at_, end - at_));
    at_ = end + 1;
    return s;
  }
  void push(Ref v) {
    if (stack_.size() >= kMaxStack) fail("more than " + std::to_string(kMaxStack) + " values on the stack");
    stack_.push_back(std::move(v));
  }
  Ref pop() {
    if (stack_.size() <= floor()) fail("an opcode takes a value the stack does not hold");
    Ref v = std::move(stack_.back());
    stack_.pop_back();
    return v;
  }
  size_t floor() const { return marks_.empty() ? 0 : marks_.back(); }
  // The values since the last MARK, which is removed.
  std::vector<Ref> pop_mark() {
    if (marks_.empty()) fail("an opcode needs a MARK the pickle did not set");
    std::vector<Ref> items(stack_.begin() + static_cast<long>(marks_.back()), stack_.end());
    stack_.resize(marks_.back());
    marks_.pop_back();
    return items;
  }
  Ref tuple(std::vector<Ref> items) {
    auto v = std::make_shared<Value>();
    v->kind = Value::Kind::Tuple;
    for (const Ref& item : items) v->depth = std::max(v->depth, item->depth + 1);
    if (v->depth > kMaxDepth) fail("tuples nested past " + std::to_string(kMaxDepth) + " levels");
    v->items = std::move(items);
    return v;
  }
  void memo_put(uint64_t key) {
    if (stack_.size() <= floor()) fail("a PUT with nothing to remember");
    if (memo_.size() >= kMaxMemo && memo_.count(key) == 0) fail("more memo entries than a checkpoint holds");
    memo_[key] = stack_.back();
  }
  void memo_get(uint64_t key) {
    const auto it = memo_.find(key);
    if (it == memo_.end()) fail("a GET of memo entry " + std::to_string(key) + ", never put");
    push(it->second);
  }
  int64_t integer(const Ref& v, const char* field) const {
    if (v->kind != Value::Kind::Int) fail(std::string("a tensor's ") + field + " is not an integer");
    return v->number;
  }
  // The dimensions of a size or stride tuple, each in [0, kMaxElements].
  std::vector<int64_t> dims(const Ref& v, const char* field) const {
    if (v->kind != Value::Kind::Tuple || v->items.size() > kMaxDims)
      fail(std::string("a tensor's ") + field + " is not a tuple of at most 16 integers");
    std::vector<int64_t> out;
    for (const Ref& item : v->items) {
      const int64_t d = integer(item, field);
      if (d < 0 || static_cast<uint64_t>(d) > kMaxElements)
        fail(std::string("a tensor's ") + field + " is out of range");
      out.push_back(d);
    }
    return out;
  }

  void step(unsigned char op);
  void persistent_id();
  void reduce();
  void rebuild_tensor(const std::vector<Ref>& args);
  void set_items(std::vector<Ref> items);

  std::string_view in_;
  size_t at_ = 0;
  const std::string& what_;
  const std::function<int64_t(const std::string&)>& record_bytes_;
  std::vector<Ref> stack_;
  std::vector<size_t> marks_;
  std::map<uint64_t, Ref> memo_;
  std::vector<TensorDeclaration> tensors_;
};

void Machine::step(unsigned char op) {
  using K = Value::Kind;
  switch (op) {
    case 0x80: take(1); return;  // PROTO
    case '(':
      if (static_cast<int>(marks_.size()) >= kMaxDepth) fail("MARKs nested past 64 levels");
      marks_.push_back(stack_.size());
      return;
    case 'c': {  // GLOBAL
      std::string module = line();
      push(make(K::Global, 0, module + " " + line()));
      return;
    }
    case 'q': memo_put(little(1)); return;
    case 'r': memo_put(little(4)); return;
    case 'h': memo_get(little(1)); return;
    case 'j': memo_get(little(4)); return;
    case 'N': push(make(K::None)); return;
    case 0x88: push(make(K::Bool, 1)); return;
    case 0x89: push(make(K::Bool, 0)); return;
    case 'K': push(make(K::Int, static_cast<int64_t>(little(1)))); return;
    case 'M': push(make(K::Int, static_cast<int64_t>(little(2)))); return;
    case 'J': push(make(K::Int, static_cast<int32_t>(little(4)))); return;
    case 0x8a: {  // LONG1: n bytes, little-endian two's complement; voxeld reads up to 8
      const size_t n = static_cast<unsigned char>(*take(1));
      if (n > 8) fail("an integer of " + std::to_string(n) + " bytes");
      uint64_t v = n == 0 ? 0 : little(n);
      if (n > 0 && n < 8 && (v >> (8 * n - 1)) != 0) v |= ~0ull << (8 * n);  // sign-extend
      push(make(K::Int, static_cast<int64_t>(v)));
      return;
    }
    case 'G':
      take(8);
      push(make(K::Float));
      return;
    case 'X':
    case 'B': {  // BINUNICODE, BINBYTES
      const uint64_t n = little(4);
      push(make(K::String, 0, std::string(take(n), n)));
      return;
    }
    case 0x8c:
    case 'C': {  // SHORT_BINUNICODE, SHORT_BINBYTES
      const uint64_t n = little(1);
      push(make(K::String, 0, std::string(take(n), n)));
      return;
    }
    case ')': push(tuple({})); return;
    case 't': push(tuple(pop_mark())); return;
    case 0x85:
    case 0x86:
    case 0x87: {  // TUPLE1..3
      std::vector<Ref> items(op - 0x84);
      for (size_t i = items.size(); i-- > 0;) items[i] = pop();
      push(tuple(std::move(items)));
      return;
    }
    case ']': push(make(K::List)); return;
    case '}': push(make(K::Dict)); return;
    case 'a':
      pop();
      if (stack_.size() <= floor() || stack_.back()->kind != K::List) fail("APPEND to no list");
      return;
    case 'e':
      pop_mark();
      if (stack_.size() <= floor() || stack_.back()->kind != K::List) fail("APPENDS to no list");
      return;
    case 's': {
      Ref value = pop(), key = pop();
      set_items({key, value});
      return;
    }
    case 'u': set_items(pop_mark()); return;
    case 'Q': persistent_id(); return;
    case 'R': reduce(); return;
    case 0x81: {  // NEWOBJ: a TorchScript class's object (the archive's module)
      const Ref args = pop(), cls = pop();
      if (cls->kind != K::Global || cls->text.rfind("__torch__", 0) != 0 || args->kind != K::Tuple)
        fail("NEWOBJ of '" + cls->text + "', not a TorchScript class");
      push(make(K::Object));
      return;
    }
    case 'b': {  // BUILD: the object's state
      const Ref state = pop();
      if (state->kind == K::Storage) fail("a storage used as an object's state");
      if (stack_.size() <= floor() || stack_.back()->kind != K::Object) fail("BUILD of something not an object");
      return;
    }
    default: {
      char hex[8];
      std::snprintf(hex, sizeof(hex), "0x%02x", op);
      fail(std::string("pickle opcode ") + hex + ", which LibTorch's checkpoints do not use");
    }
  }
}

// Dict entries (key, value, key, value, ...): a tensor stored under a name takes that name.
void Machine::set_items(std::vector<Ref> items) {
  if (items.size() % 2 != 0) fail("SETITEMS with an odd number of values");
  if (stack_.size() <= floor() || stack_.back()->kind != Value::Kind::Dict) fail("SETITEM on no dict");
  for (size_t i = 0; i < items.size(); i += 2) {
    const Ref &key = items[i], &value = items[i + 1];
    if (value->kind == Value::Kind::Storage) fail("a storage stored where a tensor belongs");
    if (key->kind == Value::Kind::String && value->kind == Value::Kind::Tensor) {
      TensorDeclaration& t = tensors_[static_cast<size_t>(value->number)];
      if (t.name.empty()) t.name = key->text;
    }
  }
}

// ('storage', torch.<Type>Storage, key, location, numel): the storage's declared size must be its record's.
void Machine::persistent_id() {
  const Ref id = pop();
  if (id->kind != Value::Kind::Tuple || id->items.size() != 5 || id->items[0]->text != "storage" ||
      id->items[1]->kind != Value::Kind::Global || id->items[2]->kind != Value::Kind::String ||
      id->items[4]->kind != Value::Kind::Int)
    fail("a persistent id that is not LibTorch's ('storage', type, key, location, numel)");
  auto storage = std::make_shared<Value>();
  storage->kind = Value::Kind::Storage;
  storage->text = id->items[2]->text;
  storage->item_bytes = storage_item_bytes(id->items[1]->text);
  storage->number = id->items[4]->number;
  if (storage->item_bytes == 0) fail("storage type '" + id->items[1]->text + "', which voxeld does not read");
  if (storage->number < 0 || static_cast<uint64_t>(storage->number) > kMaxElements)
    fail("storage '" + storage->text + "' declares " + std::to_string(storage->number) + " elements");
  const int64_t declared = storage->number * storage->item_bytes;
  const int64_t stored = record_bytes_(storage->text);
  // LibTorch reads no record for an empty storage.
  if (declared > 0 && stored != declared)
    fail("storage '" + storage->text + "' declares " + std::to_string(declared) + " bytes, its record holds " +
         (stored < 0 ? std::string("none (no such record)") : std::to_string(stored)));
  push(storage);
}

void Machine::reduce() {
  const Ref args = pop(), callable = pop();
  if (callable->kind != Value::Kind::Global || args->kind != Value::Kind::Tuple)
    fail("REDUCE of something not a known function");
  const std::string& name = callable->text;
  if (name == "torch._utils _rebuild_tensor_v2" || name == "torch._utils _rebuild_tensor") {
    rebuild_tensor(args->items);
  } else if (name == "collections OrderedDict") {
    push(make(Value::Kind::Dict));
  } else if (name == "torch.jit._pickle build_intlist" || name == "torch.jit._pickle build_doublelist" ||
             name == "torch.jit._pickle build_boollist") {
    push(make(Value::Kind::List));
  } else {
    fail("a call of '" + name + "', which LibTorch's checkpoints do not make");
  }
}

// (storage, offset, sizes, strides, ...): every element the tensor can address lies inside its storage.
void Machine::rebuild_tensor(const std::vector<Ref>& args) {
  if (args.size() < 4 || args[0]->kind != Value::Kind::Storage) fail("a tensor rebuilt from no storage");
  TensorDeclaration t;
  t.storage_key = args[0]->text;
  t.item_bytes = args[0]->item_bytes;
  t.storage_numel = static_cast<uint64_t>(args[0]->number);
  const int64_t offset = integer(args[1], "offset");
  if (offset < 0 || static_cast<uint64_t>(offset) > kMaxElements) fail("a tensor's offset is out of range");
  t.offset = static_cast<uint64_t>(offset);
  t.sizes = dims(args[2], "sizes");
  t.strides = dims(args[3], "strides");
  if (t.sizes.size() != t.strides.size())
    fail("a tensor with " + std::to_string(t.sizes.size()) + " sizes and " + std::to_string(t.strides.size()) +
         " strides");
  // Each factor is at most 2^40, so neither the count nor the highest index reached (at most 17 terms of 2^40)
  // overflows 64 bits once each step is bounded.
  uint64_t numel = 1, last = t.offset;
  for (size_t d = 0; d < t.sizes.size(); ++d) {
    const uint64_t size = static_cast<uint64_t>(t.sizes[d]), stride = static_cast<uint64_t>(t.strides[d]);
    if (size > 0 && numel > kMaxElements / size) fail("a tensor of more than 2^40 elements");
    numel *= size;
    if (size > 1 && stride > kMaxElements / (size - 1)) fail("a tensor whose strides reach past 2^40 elements");
    if (size > 0) last += (size - 1) * stride;
  }
  if (numel > 0 && last >= t.storage_numel)
    fail("a tensor of " + std::to_string(static_cast<uint64_t>(numel)) + " elements reaches element " +
         std::to_string(static_cast<uint64_t>(last)) + " of storage '" + t.storage_key + "', which holds " +
         std::to_string(t.storage_numel));
  tensors_.push_back(std::move(t));
  push(make(Value::Kind::Tensor, static_cast<int64_t>(tensors_.size() - 1)));
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

uint64_t TensorDeclaration::numel() const {
  uint64_t n = 1;
  for (const int64_t s : sizes) n *= static_cast<uint64_t>(s);
  return n;
}

std::vector<TensorDeclaration> read_tensor_declarations(
    std::string_view pickle, const std::string& what, const std::function<int64_t(const std::string&)>& record_bytes) {
  return Machine(pickle, what, record_bytes).run();
}

const TensorDeclaration* CheckpointArchive::find(const std::string& name) const {
  for (const TensorDeclaration& t : tensors)
    if (t.name == name) return &t;
  return nullptr;
}

bool CheckpointArchive::byte_tensor(const std::string& name, std::string* out) const {
  const TensorDeclaration* t = find(name);
  if (t == nullptr || t->item_bytes != 1 || t->sizes.size() != 1 || (t->numel() > 1 && t->strides[0] != 1))
    return false;
  out->clear();
  if (t->numel() == 0) return true;
  for (const ZipRecord& r : records) {
    if (r.name != prefix + "/data/" + t->storage_key) continue;
    std::string inflated;
    const std::string_view bytes = zip_record_bytes(file_bytes, r, inflated);
    *out = std::string(bytes.substr(t->offset, t->numel()));  // inside the record: checked when declared
    return true;
  }
  return false;
}

std::string record_fingerprint(const std::vector<ZipRecord>& records) {
  uint64_t h = 1469598103934665603ull;
  for (const ZipRecord& r : records) {
    for (const char ch : r.name + ":" + std::to_string(r.crc32) + ";") {
      h ^= static_cast<unsigned char>(ch);
      h *= 1099511628211ull;
    }
  }
  char hex[17];
  std::snprintf(hex, sizeof(hex), "%016llx", static_cast<unsigned long long>(h));
  return hex;
}

std::string first_member_file(const std::string& path, const CheckpointArchive& archive, CheckpointArchive* first) {
  std::string name, fingerprint;
  if (!archive.byte_tensor("member.0.file", &name)) return "";
  if (!archive.byte_tensor("member.0.fingerprint", &fingerprint))
    throw invalid_input(path + ": names its first model's file without that file's fingerprint");
  const std::string sibling = (std::filesystem::path(path).parent_path() / name).string();
  std::error_code ec;
  if (name.empty() || name.find('/') != std::string::npos || name.find('\0') != std::string::npos ||
      !std::filesystem::is_regular_file(sibling, ec))
    throw invalid_input(path + ": its first model is the file " + name + " beside it, which is missing");
  *first = verify_checkpoint_archive(sibling);
  if (first->find("member.0.file") != nullptr || first->find("member.1.voxeld_config") != nullptr)
    throw invalid_input(path + ": its first model " + name + " is itself an ensemble; a pair names a single model");
  if (record_fingerprint(first->records) != fingerprint)
    throw invalid_input(path + ": its first model " + name + " beside it is not the file it was made with");
  return sibling;
}

CheckpointArchive verify_checkpoint_archive(const std::string& path) {
  CheckpointArchive archive;
  archive.records = verify_zip_archive(path, &archive.file_bytes);
  std::map<std::string, const ZipRecord*> by_name;
  for (const ZipRecord& r : archive.records) {
    by_name[r.name] = &r;
    const size_t slash = r.name.find('/');
    if (slash != std::string::npos && r.name.substr(slash) == "/data.pkl") {
      if (!archive.prefix.empty()) throw invalid_input(path + ": damaged or not a voxeld checkpoint: two data.pkl");
      archive.prefix = r.name.substr(0, slash);
    }
  }
  if (archive.prefix.empty()) throw invalid_input(path + ": damaged or not a voxeld checkpoint: no data.pkl");
  for (const ZipRecord& r : archive.records) {
    if (r.name.rfind(archive.prefix + "/", 0) != 0)
      throw invalid_input(path + ": damaged or not a voxeld checkpoint: record '" + r.name + "' outside its folder");
    if (!ends_with(r.name, ".pkl") && !ends_with(r.name, "debug_pkl")) continue;
    const bool data = r.name == archive.prefix + "/data.pkl";
    const auto record_bytes = [&](const std::string& key) -> int64_t {
      if (!data) return -1;  // constants and debug pickles: voxeld's checkpoints keep no tensors there
      const auto it = by_name.find(archive.prefix + "/data/" + key);
      return it == by_name.end() ? -1 : static_cast<int64_t>(it->second->unpacked_size);
    };
    std::string inflated;
    const std::string_view bytes = zip_record_bytes(archive.file_bytes, r, inflated);
    std::vector<TensorDeclaration> tensors =
        read_tensor_declarations(bytes, path + ": record '" + r.name + "'", record_bytes);
    if (data) archive.tensors = std::move(tensors);
  }
  return archive;
}

}  // namespace voxeld
